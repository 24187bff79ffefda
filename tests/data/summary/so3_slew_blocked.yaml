# A slew whose goal attitude points the telescope (body z) into the Sun keep-out cone: the
# CLF-CBF-QP stops at the cone's edge, tracking cannot converge (issue 16 "Stalls").
name: so3-slew-blocked
system:
  manifold: SO3
  inertia: [1.0, 1.2, 0.9]
  gravity_torque: [0.0, 0.0, 0.0]
reference:
  kind: constant
  attitude: {axis: [1, 0, 0], angle_deg: 120}
constraints:
  - name: sun_keep_out
    shape: pointing
    body_axis: [0, 0, 1]
    direction: [0.0, -0.866, -0.5]
    half_angle_deg: 30
    keep: outside
    gamma: 1.0
    mu: 5.0
clf: {alpha: 1.0, eps: 0.3, eta: 0.5}
qp:
  H: identity
  lambda: 1000.0
  input_bounds: {max_abs: 2.0}
  fallback: least_violation
controller: {kind: clf_cbf_qp, kp: 1.0, kd: 1.5}
initial: {q: {axis: [1, 0, 0], angle: 0.0}, v: [0, 0, 0]}
simulation: {t_final: 120.0, dt: 0.01, control_period: null, project: false}
