# A spherical pendulum (bob at l q) on a circle and a point mass sent to a point of that circle;
# a 0.3 m separation between the bob and the mass (geocbf_spec.product_examples.pendulum_and_mass).
name: pendulum-and-mass
system:
  manifold: product
  bodies:
    - {name: bob, manifold: S2, mass: 1.0, length: 1.0, gravity: 9.81}
    - {name: mass, manifold: R3, mass: 1.0}
reference:
  bob: {kind: circle, axis: [0, 0, -1], half_angle: 0.6, rate: 1.5, phase: 0.0}
  mass: {kind: constant, point: [-0.5646424733950354, 0.0, -0.8253356149096783]}
initial:
  bob: {q: [0.5646424733950354, 0.0, -0.8253356149096783], v: [0.0, -0.8469637100925531, 0.0]}
  mass: {q: [-1.5, 0.5, -0.8]}
constraints:
  - {name: apart, shape: separation, bodies: [[bob, mass]], distance: 0.3, gamma: 2.0, mu: 10.0}
clf: {alpha: 4.0, eps: 0.5, eta: 1.0}
controller: {kind: safety_filter, kp: 4.0, kd: 3.0}
simulation: {t_final: 8.0, dt: 0.002}
