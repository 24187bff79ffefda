# Known answer (issue 13): an intruder ball (radius 1, keep outside, gamma 2, mu 10) moving along
# +x at 3 m/s overtakes a point mass (m = 1) whose speed is limited to 1 m/s (shape: speed,
# mu 0.1); input box |u_j| <= 4. FAIL at a reported t. Why it is certain: with d = q - p(t) and
# w = v - 3 e1, g = (|d|^2 - 1)/2, gdot = d.w, phi0 = d, phi1 = 2 gdot + |w|^2; the speed row is
# -2 v.u + 0.1 (1 - |v|^2)^3 >= 0. At d = D e1, v = e1 (fleeing at full speed, |w| = 2) with
# D = 1 + sqrt(2) (then h = 2 g + gdot = D^2 - 1 - 2 D = 0) the speed row forces u_1 <= 0 while
# the intruder row reads D u_1 + 2 gdot + |w|^2 = D u_1 - 4 D + 4 >= 0, i.e. u_1 >= 4 - 4/D =
# 2.34 > 0: infeasible for every input (both rows involve u_1 only). By continuity the rows stay
# incompatible (with the box) on an open set of states of C around it (h > 0, |v| < 1, v a few
# degrees off d), at every t at which the intruder is in the box: feasibility depends on t and the
# counterexamples carry their t. Without the speed limit the same spec has no counterexample in
# this sampling (the mass could out-accelerate the intruder): the speed limit is the cause. The
# slab |y|, |z| <= 0.5 around the intruder's path and |v| <= 1 (= the limit, so K's velocities
# contain C's) keep the infeasible set a visible fraction of K.
name: fault-moving-obstacle-overtakes
spec: ../specs/paper_fig2_point_mass.yaml
overrides:
  reference: {x: 2.0, y: 0.0, z: 0.0}  # the mass holds (2, 0, 0)
  constraints:
    - {name: intruder, shape: ball, keep: outside, radius: 1.0, gamma: 2.0, mu: 10.0,
       center: {kind: sines, x: {offset: -4.0, rate: 3.0}, y: 0.0, z: 0.0}}
    - {name: speed_limit, shape: speed, max: 1.0, mu: 0.1}
  qp: {input_bounds: {max_abs: 4.0}}
  initial: {q: [2.0, 0.0, 0.0], v: [0.0, 0.0, 0.0]}
  simulation: {t_final: 4.0}
  verification:
    velocity_bound: 1.0
    position_bounds: {lower: [-3.0, -0.5, -0.5], upper: [3.0, 0.5, 0.5]}
settings: {samples: 20000, seed: 0}
expect:
  verdict: fail
  checks: {feasibility: FAIL}
  counterexamples: true
