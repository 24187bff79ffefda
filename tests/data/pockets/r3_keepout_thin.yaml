# A thin infeasible pocket (tests/test_falsify.py; the campaign verify/fault_thin_pocket_keepout.yaml
# explains the formula): infeasible only near a coordinate axis at distance 3.23..3.35, moving
# radially inward at about the speed bound with h ~ 0. Sampling: 0 of 950781 states of C
# infeasible (1e6 draws, seed 0); the exact minimum margin is about -0.098.
name: pocket-r3-keepout-thin
system: {manifold: R3, mass: 1.0, gravity: [0.0, 0.0, 0.0]}
reference: {kind: constant, point: [0.0, 0.0, 2.0]}
constraints:
  - {name: obstacle, center: [0.0, 0.0, 0.0], keep: outside, radius: 1.0, gamma: 2.0, mu: 10.0}
clf: {alpha: 4.0, eps: 1.0, eta: 1.0}
qp: {H: identity, lambda: 1000.0, input_bounds: {max_abs: 3.2}, fallback: zero}
controller: {kind: clf_cbf_qp, kp: 4.0, kd: 3.0}
initial: {q: [2.0, 0.0, 0.0], v: [0.0, 0.0, 0.0]}
simulation: {t_final: 5.0, dt: 0.001, control_period: null, project: false}
verification:
  samples: 20000
  seed: 0
  velocity_bound: 3.0
  position_bounds: {lower: [-3.5, -3.5, -3.5], upper: [3.5, 3.5, 3.5]}
