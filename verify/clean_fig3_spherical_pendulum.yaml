# Clean example spec, verified as shipped: it must never produce a counterexample. The verdict is
# inconclusive rather than pass when the evidence is only statistical (the margin certificate
# min m - L r > 0 needs far more samples in a 4-6 dimensional TM) or when D_CBF meets the
# boundary of C (SO3 keep-in centred at a reachable attitude: Prop. 2 (ii) fails, no counterexample).
name: clean-fig3_spherical_pendulum
description: specs/paper_fig3_spherical_pendulum.yaml as shipped (verification block of the spec)
spec: ../specs/paper_fig3_spherical_pendulum.yaml
settings: {samples: 20000, seed: 0}
expect:
  verdict: [pass, inconclusive]
  checks: {initial_state: PASS}
  counterexamples: false
