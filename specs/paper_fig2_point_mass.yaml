# Paper Fig. 2: a point mass on R^3 confined between two concentric spheres, tracking a reference
# that mistakenly passes through the inner sphere and leaves the outer one.
name: paper-fig2-point-mass
system:
  manifold: R3
  mass: 1.0
  gravity: [0.0, 0.0, 0.0]
reference:
  kind: sines
  x: {terms: [{amplitude: 3.5, frequency: 0.5, phase: 1.5707963267948966}]}   # 3.5 cos(t/2)
  y: {terms: [{amplitude: 0.5, frequency: 0.5, phase: 0.0}]}                  # 0.5 sin(t/2)
  z: 0.2
constraints:
  - name: inner_sphere            # obstacle: keep out of the ball of radius 1
    center: [0.0, 0.0, 0.0]
    keep: outside
    radius: 1.0
    gamma: 2.0
    mu: 10.0
  - name: outer_sphere            # workspace: keep inside the ball of radius 3
    center: [0.0, 0.0, 0.0]
    keep: inside
    radius: 3.0
    gamma: 2.0
    mu: 10.0
clf: {alpha: 4.0, eps: 1.0, eta: 1.0}
qp:
  H: identity
  lambda: 1000.0
  input_bounds: null
  fallback: zero
controller: {kind: clf_cbf_qp, kp: 4.0, kd: 3.0}
initial: {q: [2.0, 0.0, 0.0], v: [0.0, 0.0, 0.0]}
simulation: {t_final: 20.0, dt: 0.001, control_period: null, project: false}
verification:
  samples: 20000
  seed: 0
  velocity_bound: 3.0
  input_bound: 50.0
  certify_cells: 3000000          # budget of `geocbf verify --certify` (PASS: every cell decided)
