# A rigid body on SO(3): keep the attitude within 100 deg of the identity (keep-in) and at least
# 30 deg away from a forbidden attitude (yaw 90 deg, keep-out), while the reference sweeps the
# yaw through the forbidden attitude and past the keep-in limit.
name: so3-rigid-body-cones
system:
  manifold: SO3
  inertia: [1.0, 1.2, 1.5]
  gravity_torque: [0.0, 0.0, 0.0]
reference:
  kind: zyx
  yaw: {terms: [{amplitude: 1.9, frequency: 0.5, phase: 0.0}]}
  pitch: {terms: [{amplitude: 0.2, frequency: 0.7, phase: 0.0}]}
  roll: {terms: [{amplitude: 0.3, frequency: 1.0, phase: 0.0}]}
constraints:
  - name: keep_in
    center: {axis: [0, 0, 1], angle_deg: 0}
    keep: inside
    half_angle_deg: 100
    gamma: 2.0
    mu: 10.0
  - name: keep_out
    center: {axis: [0, 0, 1], angle_deg: 90}
    keep: outside
    half_angle_deg: 30
    gamma: 2.0
    mu: 10.0
clf: {alpha: 4.0, eps: 0.5, eta: 1.0}
qp:
  H: identity
  lambda: 1000.0
  input_bounds: null
  fallback: zero
controller: {kind: clf_cbf_qp, kp: 4.0, kd: 3.0}
initial: {q: [[1, 0, 0], [0, 1, 0], [0, 0, 1]], v: [0, 0, 0]}
simulation: {t_final: 20.0, dt: 0.001, control_period: null, project: false}
verification:
  samples: 20000
  seed: 0
  velocity_bound: 3.0
  input_bound: 50.0
