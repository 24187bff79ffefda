# A 2 kg point mass in gravity with 5 N of thrust per axis: hovering needs 19.6 N upwards, so no
# admissible input tracks the reference (issue 16 "Impossible bounds").
name: r3-weak-thrust
system:
  manifold: R3
  mass: 2.0
  gravity: [0.0, 0.0, -9.81]
reference:
  kind: constant
  point: [1.0, 0.0, 1.0]
constraints:
  - {name: floor, shape: halfspace, normal: [0, 0, -1], offset: 0.0, gamma: 2.0, mu: 10.0}
clf: {alpha: 1.0, eps: 0.5, eta: 0.5}
qp:
  H: identity
  lambda: 1000.0
  input_bounds: {max_abs: 5.0}
  fallback: zero
controller: {kind: clf_cbf_qp, kp: 1.0, kd: 1.5}
initial: {q: [0.0, 0.0, 1.0], v: [0, 0, 0]}
simulation: {t_final: 10.0, dt: 0.001, control_period: null, project: false}
