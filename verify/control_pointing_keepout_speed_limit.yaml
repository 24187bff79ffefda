# Known answer (issue 13): the pointing keep-out of fault_pointing_keepout_small_torque.yaml (same
# body, cone, gains and torque box |u_j| <= 0.25) with a body-rate limit |W| <= 0.2 (shape:
# speed) is feasible at EVERY state of C: no counterexample. Proof (J = I, a0 = 0; notation of
# the fault campaign, p = s b x y, |p| = sin phi, phat = p/|p|; the speed row is
# -2 W.u + mu_s (wmax^2 - |W|^2)^3 >= 0, satisfied by every u with W.u <= 0). Split
# W = w_p phat + W_pl (W_pl in the plane of b and y): gdot = w_p sin phi, and the quadratic form
# of phi1 is >= cos(phi) w_p^2 - (1 - cos phi)/2 |W_pl|^2. Let c = phat.W/|W|.
# * c >= 0: u = 0.25 (phat - c W/|W|) (in the box, W.u = 0), phat.u = 0.25 (1 - c^2) and
#   |W_pl|^2 = (1 - c^2)|W|^2. phi <= 90 deg: the pointing row needs at most
#   (1 - cos phi)/2 (1 - c^2) wmax^2 <= 0.25 sin(phi) (1 - c^2) since tan(phi/2) <= 1 and
#   wmax^2 / 2 = 0.02 <= 0.25. phi > 90 deg: g >= cos theta and gdot >= 0 give h >= gamma cos
#   theta, and the need is <= |W|^2 - mu (gamma cos theta)^3 = 0.04 - 2.25 < 0.
# * c < 0: u = 0.25 phat (W.u < 0). phi <= 90 deg: need <= gamma |w_p| sin phi +
#   (1 - cos phi)/2 |W_pl|^2 <= (gamma wmax + wmax^2 / 2) sin phi = 0.22 sin phi < 0.25 sin phi.
#   phi > 90 deg: h >= gamma cos theta - wmax >= gamma cos(theta)/2 = 0.383 (wmax <= gamma
#   cos(theta)/2), need <= gamma wmax sin phi + wmax^2 - mu 0.383^3 < 0.25 sin phi.
# So both rows hold with the box at every state of C (also on D: the anti-aligned row is
# -|W x b|^2 + 27.5 > 0; the speed row at W = 0 is mu_s wmax^6 > 0). K's velocity ball (0.25)
# contains every velocity of C (|W| <= 0.2), so K cap C is all of C. Expected: no counterexample;
# feasibility INCONCLUSIVE or PASS (sampling), singular_set PASS or INCONCLUSIVE (D meets the
# boundary |W| = 0.2 of C).
name: control-pointing-keepout-speed-limit
spec: ../specs/so3_rigid_body_cones.yaml
overrides:
  system: {inertia: [1.0, 1.0, 1.0], gravity_torque: [0.0, 0.0, 0.0]}
  constraints:
    - {name: sun, shape: pointing, body_axis: [0, 0, 1], direction: [1, 0, 0],
       half_angle_deg: 40, keep: outside, gamma: 1.0, mu: 5.0}
    - {name: rate_limit, shape: speed, max: 0.2, mu: 5.0}
  qp: {input_bounds: {max_abs: 0.25}}
  verification: {velocity_bound: 0.25}
settings: {samples: 20000, seed: 0}
expect:
  verdict: [pass, inconclusive]
  checks: {feasibility: [PASS, INCONCLUSIVE], singular_set: [PASS, INCONCLUSIVE]}
  counterexamples: false
