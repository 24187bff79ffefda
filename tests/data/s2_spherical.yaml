name: s2-spherical
system: {manifold: S2, mass: 0.5, length: 2, gravity: 0}
reference:
  kind: spherical
  theta: 1.0
  phi: {rate: 0.5}
  frame: {axis: [1, 0, 0], angle_deg: 90}
constraints:
  - {center: [0, 0, 1], keep: outside, b: 0.1, gamma: 1, mu: 1}
clf: {alpha: 2, eps: 0.5, eta: 1}
initial: {q: [0, 1, 0], v: [0, 0, 0]}
