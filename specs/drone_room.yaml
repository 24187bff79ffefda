# A drone (a point mass under gravity) crosses a 10 m x 10 m x 3 m room from one corner to the
# other. The floor, the ceiling and four walls are half-spaces, two pillars are cylinders, an
# intruder ball crosses the room, and speed and thrust are limited.
name: drone-room
system:
  manifold: R3
  mass: 1.0
  gravity: [0.0, 0.0, -9.81]
reference:
  kind: constant
  point: [4.0, 4.0, 1.5]
constraints:
  - {name: floor, shape: halfspace, normal: [0, 0, -1], offset: -0.2, gamma: 2.0, mu: 10.0}
  - {name: ceiling, shape: halfspace, normal: [0, 0, 1], offset: 2.8, gamma: 2.0, mu: 10.0}
  - {name: wall_east, shape: halfspace, normal: [1, 0, 0], offset: 4.8, gamma: 2.0, mu: 10.0}
  - {name: wall_west, shape: halfspace, normal: [-1, 0, 0], offset: 4.8, gamma: 2.0, mu: 10.0}
  - {name: wall_north, shape: halfspace, normal: [0, 1, 0], offset: 4.8, gamma: 2.0, mu: 10.0}
  - {name: wall_south, shape: halfspace, normal: [0, -1, 0], offset: 4.8, gamma: 2.0, mu: 10.0}
  - {name: pillar_a, shape: cylinder, point: [-1.2, -0.9, 0], axis: [0, 0, 1], radius: 0.5, keep: outside, gamma: 2.0, mu: 10.0}
  - {name: pillar_b, shape: cylinder, point: [1.1, 1.4, 0], axis: [0, 0, 1], radius: 0.5, keep: outside, gamma: 2.0, mu: 10.0}
  - name: intruder
    shape: ball
    keep: outside
    radius: 0.6
    gamma: 2.0
    mu: 10.0
    center: {kind: sines, x: {offset: 4.0, rate: -0.6}, y: {offset: -3.0, rate: 0.6}, z: 1.2}
  - {name: speed_limit, shape: speed, max: 2.0, mu: 10.0}
clf: {alpha: 1.0, eps: 0.5, eta: 0.5}
qp:
  H: identity
  lambda: 1000.0
  input_bounds: {lower: [-6, -6, 0], upper: [6, 6, 20]}
  fallback: least_violation
controller: {kind: clf_cbf_qp, kp: 1.0, kd: 1.5}
initial: {q: [-4.0, -4.0, 1.0], v: [0, 0, 0]}
simulation: {t_final: 20.0, dt: 0.001, control_period: null, project: false}
verification:
  samples: 20000
  seed: 0
  velocity_bound: 2.0
  input_bound: 20.0
