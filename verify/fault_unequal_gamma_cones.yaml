# Planted fault (MATH.md 6): two coaxial cones on S2 (band 30..40 deg around the downward
# vertical) with unequal gamma (4 vs 1, mu = 1): antiparallel rows that fail on a set of positive
# measure. Expected: feasibility FAIL (states of C at distance > 0 from D).
name: fault-unequal-gamma-cones
spec: ../specs/paper_fig3_spherical_pendulum.yaml
overrides:
  constraints:
    - {name: inner_cone, center: [0, 0, -1], keep: outside, half_angle_deg: 30, gamma: 4.0, mu: 1.0}
    - {name: outer_cone, center: [0, 0, -1], keep: inside, half_angle_deg: 40, gamma: 1.0, mu: 1.0}
  initial: {q: [-0.573576436351046, 0.0, -0.8191520442889918], v: [0.0, 1.0, 0.0]}
settings: {samples: 20000, seed: 0}
expect:
  verdict: fail
  checks: {feasibility: FAIL}
  counterexamples: true
