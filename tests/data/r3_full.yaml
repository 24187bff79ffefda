# Point mass on R3: every key, and the conveniences.
name: r3-full
system:
  manifold: R3
  mass: 1.5
  gravity: [0, 0, -9.81]
reference:
  kind: sines
  x: {offset: 0.5, rate: 0.1, terms: [{amplitude: 1.0, frequency: 2.0, phase: 0.3}]}
  y: 0.25                         # a bare number is a constant signal
  z: {terms: [{amplitude: 0.5, frequency: 1.0}]}
constraints:
  - name: ball
    center: [0, 0, 0]
    keep: inside
    radius: 3.0                   # b = r^2/2 = 4.5
    gamma: 2.0
    mu: 5.0
  - center: [1, 1, 0]             # name defaults to c1
    keep: outside
    b: 0.125
    gamma: 1.0
    mu: 1.0e1
clf: {alpha: 4.0, eps: 1.0, eta: 0.5}
qp:
  H: [1, 2, 3]                    # diagonal
  lambda: 500
  input_bounds: {max_abs: 20.0}
  fallback: least_violation
  backend: cvxpy
controller: {kind: safety_filter, kp: 5, kd: 2}
initial: {q: [0.1, 0.2, 0.3], v: [0, 0, 0.5]}
simulation: {t_final: 5, dt: 1e-3, control_period: 0.01, project: true}
verification:
  samples: 1000
  seed: 7
  velocity_bound: 2.0
  input_bound: 40
  position_bounds: {lower: [-3, -3, -3], upper: [3, 3, 3]}
