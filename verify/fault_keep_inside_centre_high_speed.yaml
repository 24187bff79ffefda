# Planted fault (MATH.md 6): at the centre of a keep-inside constraint (here R = I for
# keep_in_hanging, which lies in C) phi0 = 0 and the row degenerates to -|W|^2 + mu (gamma b)^3
# >= 0: infeasible for every input once |W| > sqrt(mu (gamma b)^3) = 6.72. The velocity bound is
# raised to 8 and the admissible input box made huge (1e6), so the sampled states of C are all
# feasible and the failure is found ON D (singular_set FAIL, distance to D = 0).
name: fault-keep-inside-centre-high-speed
spec: ../specs/so3_3d_pendulum_gravity.yaml
overrides:
  verification: {velocity_bound: 8.0, input_bound: 1.0e6}
settings: {samples: 20000, seed: 0}
expect:
  verdict: fail
  checks: {singular_set: FAIL, feasibility: [INCONCLUSIVE, PASS]}
  counterexamples: true
