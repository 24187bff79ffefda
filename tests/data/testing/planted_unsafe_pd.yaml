# Planted fault for the geocbf.testing properties: the paper's point-mass scenario with the
# plain geometric PD controller, which ignores the constraints. forward_invariance and
# h_scaling_safety must FAIL on it with a shrunk, replayable counterexample.
name: planted-unsafe-pd
system:
  manifold: R3
  mass: 1.0
reference:
  kind: sines
  x: {terms: [{amplitude: 3.5, frequency: 0.5, phase: 1.5707963267948966}]}
  y: {terms: [{amplitude: 0.5, frequency: 0.5, phase: 0.0}]}
  z: 0.2
constraints:
  - name: inner_sphere
    center: [0.0, 0.0, 0.0]
    keep: outside
    radius: 1.0
    gamma: 2.0
    mu: 10.0
  - name: outer_sphere
    center: [0.0, 0.0, 0.0]
    keep: inside
    radius: 3.0
    gamma: 2.0
    mu: 10.0
clf: {alpha: 4.0, eps: 1.0, eta: 1.0}
controller: {kind: geometric_pd, kp: 4.0, kd: 3.0}
initial: {q: [2.0, 0.0, 0.0], v: [0.0, 0.0, 0.0]}
simulation: {t_final: 20.0, dt: 0.001}
