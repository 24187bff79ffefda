# A thin infeasible pocket on S2 (tests/test_falsify.py): a keep-out cap of 30 deg and a torque
# bound 9 a little below the critical one (about 9.12) -- infeasible only near the cap at the
# speed bound. Sampling: 0 of 836249 states of C infeasible (1e6 draws, seed 0, before sampling
# inside C); falsification reaches a margin of -0.12.
name: pocket-s2-cap-thin
system: {manifold: S2, mass: 1.0, length: 1.0, gravity: 0.0}
reference: {kind: constant, point: [1.0, 0.0, 0.0]}
constraints:
  - {name: cap, center: [0, 0, -1], keep: outside, half_angle_deg: 30, gamma: 3.0, mu: 10.0}
clf: {alpha: 4.0, eps: 1.0, eta: 1.0}
qp: {H: identity, lambda: 1000.0, input_bounds: {max_abs: 9.0}, fallback: zero}
controller: {kind: clf_cbf_qp, kp: 4.0, kd: 3.0}
initial: {q: [1.0, 0.0, 0.0], v: [0, 0, 0]}
simulation: {t_final: 5.0, dt: 0.001, control_period: null, project: false}
verification: {samples: 20000, seed: 0, velocity_bound: 3.0}
