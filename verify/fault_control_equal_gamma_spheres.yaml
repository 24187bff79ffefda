# Control for fault_unequal_gamma_spheres: the same thin shell with EQUAL gamma is jointly
# feasible everywhere in C (MATH.md 6: b_in + b_out = mu (h_in^3 + h_out^3) >= 0). No
# counterexample may be reported.
name: control-equal-gamma-spheres
spec: ../specs/paper_fig2_point_mass.yaml
overrides:
  constraints:
    - {name: inner_sphere, center: [0, 0, 0], keep: outside, radius: 1.0, gamma: 2.5, mu: 1.0}
    - {name: outer_sphere, center: [0, 0, 0], keep: inside, radius: 1.2, gamma: 2.5, mu: 1.0}
  initial: {q: [1.1, 0.0, 0.0], v: [0.0, 0.0, 0.0]}
settings: {samples: 20000, seed: 0}
expect:
  verdict: [pass, inconclusive]
  checks: {feasibility: [PASS, INCONCLUSIVE]}
  counterexamples: false
