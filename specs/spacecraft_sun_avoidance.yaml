# A spacecraft slews 120 deg about its x axis, rest to rest. The telescope (body z) must stay
# 40 deg away from the Sun, which sits on the straight (geodesic) path of the boresight, and the
# antenna (body x) must stay within 50 deg of the Earth direction. Torques are bounded and the
# body rate is limited. Geometric PD flies the geodesic through the Sun; the CLF-CBF-QP and the
# safety filter go around the keep-out cone.
name: spacecraft-sun-avoidance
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
    direction: [0.1, -0.866, 0.5]
    half_angle_deg: 40
    keep: outside
    gamma: 1.0
    mu: 5.0
  - name: earth_keep_in
    shape: pointing
    body_axis: [1, 0, 0]
    direction: [1, 0, 0]
    half_angle_deg: 50
    keep: inside
    gamma: 2.0
    mu: 10.0
  - name: rate_limit
    shape: speed
    max: 0.6
    mu: 5.0
clf: {alpha: 1.0, eps: 0.3, eta: 0.5}
qp:
  H: identity
  lambda: 1000.0
  input_bounds: {max_abs: 2.0}
  fallback: least_violation
controller: {kind: clf_cbf_qp, kp: 1.0, kd: 1.5}
initial: {q: {axis: [1, 0, 0], angle: 0.0}, v: [0, 0, 0]}
simulation: {t_final: 40.0, dt: 0.001, control_period: null, project: false}
verification:
  samples: 20000
  seed: 0
  velocity_bound: 0.6
  input_bound: 2.0
