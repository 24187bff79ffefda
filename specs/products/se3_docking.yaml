# A 20 kg chaser with a body-frame force docks at a port (1.6, 0, 0): keep out of a 1.2 m
# sphere about the target, inside a 2.5 m approach cylinder, under 0.5 m/s, sensor (body z)
# 40 degrees away from the Sun (+y); thrust |f_j| <= 10 N, torque |tau_j| <= 0.5 N m
# (geocbf_spec.product_examples.se3_docking).
name: se3-docking
system: {manifold: SE3, mass: 20.0, inertia: [2.0, 2.5, 1.5], force_frame: body}
reference:
  position: {kind: constant, point: [1.6, 0.0, 0.0]}
  attitude: {kind: constant, attitude: {axis: [0, 0, 1], angle_deg: 180}}
initial:
  position: [-5.0, 0.6, 0.3]
  attitude: [[-0.9615543323509201, 0.03951859174987318, -0.271756410859584],
             [-0.03951859174987295, 0.9593785414744771, 0.27934046442363475],
             [0.2717564108595841, 0.2793404644236347, -0.9209328738253972]]
constraints:
  - {name: keep_out, shape: ball, center: [0, 0, 0], radius: 1.2, keep: outside, gamma: 0.5, mu: 2.0}
  - {name: corridor, shape: cylinder, point: [0, 0, 0], axis: [1, 0, 0], radius: 2.5, keep: inside, gamma: 1.0, mu: 2.0}
  - {name: speed_limit, part: position, shape: speed, max: 0.5, mu: 2.0}
  - {name: sun, shape: pointing, body_axis: [0, 0, 1], direction: [0, 1, 0], half_angle_deg: 40, keep: outside, gamma: 1.0, mu: 2.0}
clf: {alpha: 4.0, eps: 1.0, eta: 0.5}
qp:
  lambda: 1000.0
  input_bounds: {lower: [-10, -10, -10, -0.5, -0.5, -0.5], upper: [10, 10, 10, 0.5, 0.5, 0.5]}
controller: {kind: safety_filter, kp: 4.0, kd: 1.0}
simulation: {t_final: 60.0, dt: 0.02, integrator: rkmk4}
