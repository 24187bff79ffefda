# Planted fault (MATH.md 6): the same system as fault_keep_inside_centre_high_speed with real input
# bounds |u_j| <= 20. Near D the rows need input ~ |phi1 + mu h^3| / |phi0|, unbounded as
# |phi0| -> 0, so with bounds the infeasible set has positive measure around D: the sampled
# states of C fail (feasibility FAIL, clustered at small distance to D), not only D itself.
name: fault-tight-input-bounds-near-D
spec: ../specs/so3_3d_pendulum_gravity.yaml
overrides:
  qp: {input_bounds: {max_abs: 20.0}}
  verification: {velocity_bound: 8.0}
settings: {samples: 20000, seed: 0}
expect:
  verdict: fail
  checks: {feasibility: FAIL, singular_set: FAIL}
  counterexamples: true
