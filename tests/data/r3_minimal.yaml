name: r3-minimal
system: {manifold: R3, mass: 2}
reference: {kind: constant, point: [1, 0, 0]}
clf: {alpha: 4, eps: 1, eta: 1}
initial: {q: [0, 0, 0]}
