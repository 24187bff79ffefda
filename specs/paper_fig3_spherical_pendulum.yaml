# Paper Fig. 3: a spherical pendulum kept in the band between two coaxial cones around the
# downward vertical, tracking a circular reference at 45 degrees from a fast sideways start.
name: paper-fig3-spherical-pendulum
system:
  manifold: S2
  mass: 1.0
  length: 1.0
  gravity: 9.81
reference:
  kind: circle
  axis: [0, 0, -1]
  half_angle_deg: 45
  rate: -1.5
  phase: 0.0
constraints:
  - name: inner_cone              # stay at least 30 deg away from the downward vertical
    center: [0, 0, -1]
    keep: outside
    half_angle_deg: 30
    gamma: 3.0
    mu: 10.0
  - name: outer_cone              # and at most 60 deg away from it
    center: [0, 0, -1]
    keep: inside
    half_angle_deg: 60
    gamma: 3.0
    mu: 10.0
clf: {alpha: 4.0, eps: 1.0, eta: 1.0}
qp:
  H: identity
  lambda: 1000.0
  input_bounds: null
  fallback: zero
controller: {kind: clf_cbf_qp, kp: 4.0, kd: 3.0}
initial: {q: [-0.7071067811865476, 0.0, -0.7071067811865476], v: [0, 3, 0]}
simulation: {t_final: 20.0, dt: 0.001, control_period: null, project: false}
verification:
  samples: 20000
  seed: 0
  velocity_bound: 3.0
  input_bound: 50.0
  certify_cells: 1500000          # budget of `geocbf verify --certify` (PASS: every cell decided)
