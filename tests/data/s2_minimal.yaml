name: s2-minimal
system: {manifold: S2, mass: 1, length: 1}
reference: {kind: constant, point: [0, 0, -1]}
clf: {alpha: 4, eps: 1, eta: 1}
initial: {q: [1, 0, 0], v: [0, 1, 0]}
