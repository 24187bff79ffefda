# The SPEC.md example (with an initial q that is unit to 1e-9).
name: s2-cone-band
system:
  manifold: S2
  mass: 1.0
  length: 1.0
  gravity: 9.81
reference:
  kind: circle
  axis: [0, 0, -2]                # a direction: normalised
  half_angle_deg: 45
  rate_deg: -90                   # deg/s
  phase: 0.0
constraints:
  - name: inner_cone
    center: [0, 0, -1]
    keep: outside
    half_angle_deg: 30
    gamma: 3.0
    mu: 10.0
  - name: outer_cone
    center: [0, 0, -1]
    keep: inside
    half_angle: 1.2
    gamma: 3.0
    mu: 10.0
clf: {alpha: 4.0, eps: 1.0, eta: 1.0}
qp:
  H: identity
  lambda: 1000.0
  input_bounds: {lower: [-20, -20, -30], upper: [20, 20, 30]}
  fallback: zero
controller: {kind: clf_cbf_qp, kp: 4.0, kd: 3.0}
initial: {q: [-0.7071067811865476, 0, -0.7071067811865476], v: [0, 3, 0]}
simulation: {t_final: 20.0, dt: 0.001, control_period: null, project: false}
verification:
  samples: 20000
  seed: 0
  velocity_bound: 3.0
  input_bound: 50.0
  position_bounds: null
