# Planted thin pocket (issue 15 item 3): sampling misses it, falsification finds it.
# One keep-out ball (radius 1, gamma 2, mu 10) and the input box |u_j| <= 3.2 on a unit point
# mass. With g = (|x|^2 - 1)/2, gdot = x.v, h = gamma g + gdot, the single row is
# x.u + gamma x.v + |v|^2 + mu h^3 >= 0, and its margin over the box is
#   m = (gamma x.v + |v|^2 + mu h^3) / |x| + 3.2 |x|_1 / |x|.
# On a coordinate axis at distance d (|x|_1 = |x| = d), at h = 0 (x.v = -gamma g) and with the
# velocity radial (|v| = gamma g / d): m = 3.2 - gamma^2 (d^4 - 1) / (4 d^3), negative once
# d > 3.23, while the speed gamma g / d <= velocity_bound = 3 needs d <= 3.30.
# The infeasible states are therefore thin in four directions at once (d in [3.23, 3.35],
# within ~1 degree of an axis, the velocity within a few degrees of radial and near the bound,
# h ~ 0): 0 of 950781 sampled states of C are infeasible (seed 0, 1e6 samples, min sampled
# margin 0.0798), while the exact minimum is about -0.098 (replay a counterexample).
name: fault-thin-pocket-keepout
spec: ../specs/paper_fig2_point_mass.yaml
overrides:
  constraints:
    - {name: obstacle, center: [0.0, 0.0, 0.0], keep: outside, radius: 1.0, gamma: 2.0, mu: 10.0}
  qp: {input_bounds: {max_abs: 3.2}}
  simulation: {t_final: 5.0}
  verification:
    velocity_bound: 3.0
    position_bounds: {lower: [-3.5, -3.5, -3.5], upper: [3.5, 3.5, 3.5]}
settings: {samples: 20000, seed: 0}
expect:
  verdict: fail
  checks: {feasibility: FAIL}
  counterexamples: true
