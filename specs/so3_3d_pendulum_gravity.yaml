# A 3D pendulum (rigid body on a pivot) with gravity torque tau_g = (R^T e3) x mgrho, tracking a
# rocking motion while keeping out of a 20 deg neighbourhood of a 60 deg roll and within 80 deg of
# the hanging attitude.
name: so3-3d-pendulum-gravity
system:
  manifold: SO3
  inertia: [[0.8, 0.0, 0.0], [0.0, 1.0, 0.05], [0.0, 0.05, 1.2]]
  gravity_torque: [0.0, 0.0, -2.0]
reference:
  kind: zyx
  yaw: 0.0
  pitch: {terms: [{amplitude: 0.4, frequency: 0.4, phase: 0.0}]}
  roll: {terms: [{amplitude: 1.3, frequency: 0.8, phase: 0.0}]}
constraints:
  - name: keep_in_hanging
    center: {quaternion: [1, 0, 0, 0]}
    keep: inside
    half_angle_deg: 80
    gamma: 2.0
    mu: 10.0
  - name: keep_out_roll60
    center: {axis: [1, 0, 0], angle_deg: 60}
    keep: outside
    half_angle_deg: 20
    gamma: 2.0
    mu: 10.0
clf: {alpha: 4.0, eps: 0.5, eta: 1.0}
qp:
  H: identity
  lambda: 1000.0
  input_bounds: null
  fallback: zero
controller: {kind: clf_cbf_qp, kp: 4.0, kd: 3.0}
initial: {q: {axis: [1, 0, 0], angle: 0.0}, v: [0, 0, 0]}
simulation: {t_final: 20.0, dt: 0.001, control_period: null, project: false}
verification:
  samples: 20000
  seed: 0
  velocity_bound: 3.0
  input_bound: 50.0
