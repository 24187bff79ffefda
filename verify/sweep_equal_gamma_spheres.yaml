# Sweep campaign (issue 6): the thin concentric shell of fault_control_equal_gamma_spheres with
# EQUAL gamma on both spheres (bare `gamma` sets every constraint) over a decade of gamma and
# two mu. MATH.md 6: with equal gamma the antiparallel rows are always jointly feasible in C, so
# no variant may fail and none may report a counterexample. Run it with
#   geocbf verify verify/sweep_equal_gamma_spheres.yaml --out runs/sweep-equal-gamma
# (table sweep.csv / sweep.json, plot sweep.png; as a campaign: exit 0 when every variant
# matches the expectation below, 1 otherwise).
# A sweep needs --out; loaded as a plain campaign (load_campaign, the tests) its base spec below
# is what is checked.
name: sweep-equal-gamma-spheres
spec: ../specs/paper_fig2_point_mass.yaml
overrides:
  constraints:
    - {name: inner_sphere, center: [0, 0, 0], keep: outside, radius: 1.0, gamma: 2.5, mu: 1.0}
    - {name: outer_sphere, center: [0, 0, 0], keep: inside, radius: 1.2, gamma: 2.5, mu: 1.0}
  initial: {q: [1.1, 0.0, 0.0], v: [0.0, 0.0, 0.0]}
settings: {samples: 20000, seed: 0}
sweep:
  gamma: [1.0, 2.5, 10.0]
  mu: [1.0, 10.0]
expect:
  verdict: [pass, inconclusive]
  checks: {feasibility: [PASS, INCONCLUSIVE]}
  counterexamples: false
