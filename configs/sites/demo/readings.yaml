# What the demo's simulated robots read where they are not left to read plausible values
# (patrol robot --readings FILE.yaml; patrol demo reads this file beside its site): the bushings
# of transformer T3 read hot, over their alarm limit and 78 K above T1's.
T3-front: 112.0
