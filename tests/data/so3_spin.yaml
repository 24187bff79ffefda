name: so3-spin
system: {manifold: SO3, inertia: [2, 2, 2]}
reference: {kind: spin, attitude: {axis: [0, 1, 0], angle: 0.5}, omega: [0, 0, 1]}
qp: {H: 3.0}
clf: {alpha: 3, eps: 1, eta: 1}
initial: {q: [[1, 0, 0], [0, 1, 0], [0, 0, 1]], v: [0, 0, 0]}
