# Planted fault (MATH.md 6): two concentric spheres (R3) with unequal gamma. The two rows are
# antiparallel; feasibility needs b_in + b_out >= 0, i.e.
#   (gamma_in - gamma_out) r rho + mu (h_in^3 + h_out^3) >= 0      (rho = radial speed),
# which fails near the outer sphere moving inwards when roughly
#   gamma_in - gamma_out > mu gamma_in^2 (b_out - b_in)^2.
# The paper's radii (1, 3) and mu = 10 are far from that regime (gamma 1 vs 4 stays feasible), so
# the shell is thinned (radii 1 and 1.2) and mu lowered to 1. Expected: infeasible on a set of
# positive measure (feasibility FAIL); the equal-gamma twin is fault_control_equal_gamma_spheres.
name: fault-unequal-gamma-spheres
spec: ../specs/paper_fig2_point_mass.yaml
overrides:
  constraints:
    - {name: inner_sphere, center: [0, 0, 0], keep: outside, radius: 1.0, gamma: 4.0, mu: 1.0}
    - {name: outer_sphere, center: [0, 0, 0], keep: inside, radius: 1.2, gamma: 1.0, mu: 1.0}
  initial: {q: [1.1, 0.0, 0.0], v: [0.0, 0.0, 0.0]}
settings: {samples: 20000, seed: 0}
expect:
  verdict: fail
  checks: {feasibility: FAIL}
  counterexamples: true
