# Rigid body on SO3: every rotation form.
name: so3-full
system:
  manifold: SO3
  inertia: [[1.0, 0.1, 0.0], [0.1, 1.2, 0.0], [0.0, 0.0, 1.5]]
  gravity_torque: [0, 0, -2]
reference:
  kind: zyx
  yaw: {rate: 0.2}
  pitch: {terms: [{amplitude: 0.3, frequency: 1.0}]}
  roll: 0.1
  frame: {quaternion: [2, 0, 0, 0]}        # normalised: identity
constraints:
  - name: keep_near
    center: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
    keep: inside
    half_angle_deg: 120
    gamma: 2.0
    mu: 3.0
  - name: avoid
    center: {axis: [1, 0, 0], angle_deg: 180}
    keep: outside
    b: 0.5
    gamma: 2.0
    mu: 3.0
clf: {alpha: 2.0, eps: 0.5, eta: 1.0}
qp:
  H: [[2, 0, 0], [0, 2, 0], [0, 0, 2]]
  lambda: 1000
controller: {kind: clf_qp}
initial: {q: {quaternion: [0.9950041652780258, 0, 0, 0.09983341664682815]}, v: [0.1, 0, 0]}
