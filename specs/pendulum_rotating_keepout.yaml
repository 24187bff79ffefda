# A spherical pendulum holds a point 40 deg from the downward vertical while a 15 deg keep-out
# cone circles the vertical at the same angle and sweeps through it.
name: pendulum-rotating-keepout
system:
  manifold: S2
  mass: 1.0
  length: 1.0
  gravity: 9.81
reference:
  kind: constant
  point: [0.6427876096865394, 0.0, -0.766044443118978]
constraints:
  - name: rotating_keep_out
    keep: outside
    half_angle_deg: 15
    gamma: 3.0
    mu: 10.0
    center: {kind: circle, axis: [0, 0, -1], half_angle_deg: 40, rate: 0.5, phase_deg: 180}
clf: {alpha: 4.0, eps: 1.0, eta: 1.0}
qp:
  H: identity
  lambda: 1000.0
  input_bounds: {max_abs: 30.0}
  fallback: least_violation
controller: {kind: clf_cbf_qp, kp: 4.0, kd: 3.0}
initial: {q: [0.6427876096865394, 0.0, -0.766044443118978], v: [0, 0, 0]}
simulation: {t_final: 20.0, dt: 0.001, control_period: null, project: false}
verification:
  samples: 20000
  seed: 0
  velocity_bound: 3.0
  input_bound: 30.0
