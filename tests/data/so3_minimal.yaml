name: so3-minimal
system: {manifold: SO3, inertia: [1, 2, 3]}
reference: {kind: constant, attitude: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}
clf: {alpha: 4, eps: 1, eta: 1}
initial: {q: {axis: [0, 0, 1], angle: 0.3}}
