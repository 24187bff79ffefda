# Known answer (issue 13, MATH.md 8): a telescope sun keep-out on a free rigid body whose torque
# bound is too small at high body rate. FAIL, with counterexamples near the cone's edge or near
# the anti-aligned part of D. Why it is certain (J = I, so a0 = J^-1 (J W x W) = 0; write
# y = R^T r, phi the angle between b and y, s = -1):
#   g = cos(theta) - y.b, gdot = s y.(W x b), phi0 = s b x y (|phi0| = sin phi), and
#   phi1 = gamma gdot + s y.(W x (W x b)) = gamma gdot + W^T (cos(phi) I - (y b^T + b y^T)/2) W.
# Take a state on the cone's edge (phi = theta, g = 0) turning about the bisector of b and y,
# W = w (b + y)/|b + y|: then gdot = 0, so h = 0, and phi1 = -(1 - cos theta)/2 w^2 (the smallest
# eigenvalue of the form above). The row is phi0.u - (1 - cos theta)/2 w^2 >= 0, and over the box
# |u_j| <= 0.25 phi0.u <= 0.25 |phi0|_1 <= 0.25 sqrt(3) sin(theta). With theta = 40 deg it fails
# once w^2 > 2 sqrt(3) 0.25 / tan(20 deg) = 2.38, i.e. w > 1.55 (margin <= -1.2 at w = 3). By
# continuity the row also fails on an open set of states with g > 0, h > 0 (C's interior), which
# the sampling of K (|W| <= 3) finds. On the anti-aligned D (R b = -r, in C) the row is
# -|W x b|^2 + mu (gamma (1 + cos theta))^3 = -|W x b|^2 + 27.5: feasible for |W| <= 3. Near it
# (not on it) gdot = W.phi0 < 0 lowers h, the curvature term still reaches -(1 - cos phi)/2 |W|^2,
# and the torque available along phi0 vanishes with sin phi: the worst counterexamples lie there
# (phi about 145-160 deg; margins are scaled by 1/|phi0|).
name: fault-pointing-keepout-small-torque
spec: ../specs/so3_rigid_body_cones.yaml
overrides:
  system: {inertia: [1.0, 1.0, 1.0], gravity_torque: [0.0, 0.0, 0.0]}
  constraints:
    - {name: sun, shape: pointing, body_axis: [0, 0, 1], direction: [1, 0, 0],
       half_angle_deg: 40, keep: outside, gamma: 1.0, mu: 5.0}
  qp: {input_bounds: {max_abs: 0.25}}
  verification: {velocity_bound: 3.0}
settings: {samples: 20000, seed: 0}
expect:
  verdict: fail
  checks: {feasibility: FAIL}
  counterexamples: true
