# Clean example spec, verified as shipped: it must never produce a counterexample. The verdict is
# inconclusive rather than pass when the evidence is only statistical (the margin certificate
# min m - L r > 0 needs far more samples in a 4-6 dimensional TM) or when D_CBF meets the
# boundary of C (SO3 keep-in centred at a reachable attitude: Prop. 2 (ii) fails, no counterexample).
name: clean-so3_3d_pendulum_gravity
description: specs/so3_3d_pendulum_gravity.yaml as shipped (verification block of the spec)
spec: ../specs/so3_3d_pendulum_gravity.yaml
settings: {samples: 20000, seed: 0}
expect:
  verdict: [pass, inconclusive]
  checks: {initial_state: PASS}
  counterexamples: false
