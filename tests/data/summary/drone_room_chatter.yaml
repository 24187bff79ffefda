# A drone (point mass in gravity) in a room with walls at +-5.5 m is sent to a goal far beyond the
# east wall, with thrust bounds of +-40 N and a CLF-CBF-QP at lambda 1000 (issue 15 item 5, issue
# 16). From t ~ 1.1 s, as the east wall's CBF row brakes x, u_y chatters below its +40 N bound
# and u_z bang-bang between -40 and +40 N: 487 jumps of u_y larger than 10 N between 1 ms steps
# in 4.5 s (708 steps where some component jumps), every step "optimal". `geocbf simulate`
# counts them.
name: drone-room-chatter
system:
  manifold: R3
  mass: 1.0
  gravity: [0.0, 0.0, -9.81]
reference:
  kind: constant
  point: [20.0, 3.0, 5.0]
constraints:
  - {name: wall_east, shape: halfspace, normal: [1, 0, 0], offset: 5.5, gamma: 2.0, mu: 10.0}
  - {name: wall_west, shape: halfspace, normal: [-1, 0, 0], offset: 5.5, gamma: 2.0, mu: 10.0}
  - {name: wall_north, shape: halfspace, normal: [0, 1, 0], offset: 5.5, gamma: 2.0, mu: 10.0}
  - {name: wall_south, shape: halfspace, normal: [0, -1, 0], offset: 5.5, gamma: 2.0, mu: 10.0}
clf: {alpha: 1.0, eps: 0.5, eta: 0.5}
qp:
  H: identity
  lambda: 1000.0
  input_bounds: {max_abs: 40.0}
  fallback: least_violation
controller: {kind: clf_cbf_qp, kp: 1.0, kd: 1.5}
initial: {q: [0.0, 0.0, 1.0], v: [0, 0, 0]}
simulation: {t_final: 4.5, dt: 0.001, control_period: null, project: false, jump_threshold: 10.0}
