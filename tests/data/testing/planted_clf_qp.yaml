# Planted fault: a spherical pendulum in a cone band whose controller is the CLF-QP without CBF
# rows (kind clf_qp). The reference circles at 45 deg, inside the band, but from states at the
# band's edge moving outwards nothing keeps the pendulum in: forward_invariance must FAIL.
name: planted-clf-qp
system: {manifold: S2, mass: 1.0, length: 1.0, gravity: 9.81}
reference: {kind: circle, axis: [0, 0, -1], half_angle_deg: 45, rate: -1.5, phase: 0.0}
constraints:
  - {name: inner_cone, center: [0, 0, -1], keep: outside, half_angle_deg: 30, gamma: 3.0, mu: 10.0}
  - {name: outer_cone, center: [0, 0, -1], keep: inside, half_angle_deg: 60, gamma: 3.0, mu: 10.0}
clf: {alpha: 4.0, eps: 1.0, eta: 1.0}
controller: {kind: clf_qp}
initial: {q: [-0.7071067811865476, 0.0, -0.7071067811865476], v: [0, 1, 0]}
