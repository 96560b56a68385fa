# A first sweep to try (about 10 s on two cores, 20 runs): FSMC against SMC on the
# Section 4.2 trajectory, 4 s, with the arm's masses and drag off their nominal values.
#   uw-manipulator sweep quick.yaml --out quick            (README, Studies)
base: [paper.yaml]
controllers: [fsmc, smc]
duration: 4.0              # s
samples: 10                # every controller runs every sample (paired)
seed: 1
vary:
  plant.m1: {relative: 0.2}        # point masses ±20 %
  plant.m2: {relative: 0.2}
  plant.cd: {relative: 0.5}        # Morison drag coefficient ±50 %
