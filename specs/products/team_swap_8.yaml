# Eight unit point masses on a circle of radius 2 swap to the antipodes; a 0.5 m separation for
# each of the 28 pairs; |u_j| <= 5 (geocbf_spec.product_examples.team_swap, asymmetry 0).
name: team-swap-8
system:
  manifold: product
  bodies:
    - {name: agent0, manifold: R3, mass: 1.0}
    - {name: agent1, manifold: R3, mass: 1.0}
    - {name: agent2, manifold: R3, mass: 1.0}
    - {name: agent3, manifold: R3, mass: 1.0}
    - {name: agent4, manifold: R3, mass: 1.0}
    - {name: agent5, manifold: R3, mass: 1.0}
    - {name: agent6, manifold: R3, mass: 1.0}
    - {name: agent7, manifold: R3, mass: 1.0}
reference:
  agent0: {kind: constant, point: [-2.0, 0.0, 0.0]}
  agent1: {kind: constant, point: [-1.4142135623730951, -1.4142135623730951, 0.0]}
  agent2: {kind: constant, point: [0.0, -2.0, 0.0]}
  agent3: {kind: constant, point: [1.4142135623730951, -1.4142135623730951, 0.0]}
  agent4: {kind: constant, point: [2.0, 0.0, 0.0]}
  agent5: {kind: constant, point: [1.4142135623730951, 1.4142135623730951, 0.0]}
  agent6: {kind: constant, point: [0.0, 2.0, 0.0]}
  agent7: {kind: constant, point: [-1.4142135623730951, 1.4142135623730951, 0.0]}
initial:
  agent0: {q: [2.0, 0.0, 0.0]}
  agent1: {q: [1.4142135623730951, 1.4142135623730951, 0.0]}
  agent2: {q: [0.0, 2.0, 0.0]}
  agent3: {q: [-1.4142135623730951, 1.4142135623730951, 0.0]}
  agent4: {q: [-2.0, 0.0, 0.0]}
  agent5: {q: [-1.4142135623730951, -1.4142135623730951, 0.0]}
  agent6: {q: [0.0, -2.0, 0.0]}
  agent7: {q: [1.4142135623730951, -1.4142135623730951, 0.0]}
constraints:
  - {name: apart, shape: separation, bodies: all, distance: 0.5, gamma: 2.0, mu: 10.0}
clf: {alpha: 4.0, eps: 1.0, eta: 1.0}
qp: {H: identity, lambda: 1000.0, input_bounds: {max_abs: 5.0}}
controller: {kind: clf_cbf_qp, kp: 4.0, kd: 3.0}
simulation: {t_final: 20.0, dt: 0.01}
