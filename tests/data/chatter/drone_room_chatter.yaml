# A drone in a room that chatters (issue 15 item 5): walls at +-5.5 m as half-spaces, a floor and
# a ceiling, thrust bounds +-40 N and the paper's CLF-CBF-QP with the CLF relaxed at
# lambda = 1000. The reference sits outside the east wall, so the drone flies into the corner
# of the wall and the input box: the QP's active set flips between the east wall's CBF row and
# the thrust bound every few steps, and u jumps by tens of newtons between 1 ms steps while
# every solve is "optimal". `geocbf verify` flags it in its lipschitz check (closed loops);
# docs/verify-falsify.md (the page "Falsification, sampling inside C, chatter") explains why it happens and which settings reduce it.
name: drone-room-chatter
system:
  manifold: R3
  mass: 1.0
  gravity: [0.0, 0.0, -9.81]
reference:
  kind: constant
  point: [20.0, 5.0, 1.5]
constraints:
  - {name: floor, shape: halfspace, normal: [0, 0, -1], offset: 0.0, gamma: 2.0, mu: 10.0}
  - {name: ceiling, shape: halfspace, normal: [0, 0, 1], offset: 3.0, gamma: 2.0, mu: 10.0}
  - {name: wall_east, shape: halfspace, normal: [1, 0, 0], offset: 5.5, gamma: 2.0, mu: 10.0}
  - {name: wall_west, shape: halfspace, normal: [-1, 0, 0], offset: 5.5, gamma: 2.0, mu: 10.0}
  - {name: wall_north, shape: halfspace, normal: [0, 1, 0], offset: 5.5, gamma: 2.0, mu: 10.0}
  - {name: wall_south, shape: halfspace, normal: [0, -1, 0], offset: 5.5, gamma: 2.0, mu: 10.0}
clf: {alpha: 4.0, eps: 1.0, eta: 1.0}
qp:
  H: identity
  lambda: 1000.0
  input_bounds: {max_abs: 40.0}
  fallback: zero
controller: {kind: clf_cbf_qp, kp: 4.0, kd: 3.0}
initial: {q: [0.0, 0.0, 1.5], v: [0, 0, 0]}
simulation: {t_final: 4.5, dt: 0.001, control_period: null, project: false}
verification:
  samples: 20000
  seed: 0
  velocity_bound: 3.0
