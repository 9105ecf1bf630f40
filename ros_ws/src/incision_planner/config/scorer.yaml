# Scorer parameters: the cost weights of eqs 22-23 (paper, section VI). Changing one re-scores every plan held.
/**/scorer:
  ros__parameters:
    w_x: 10.0
    w_tau: 2.0
    w_a: 0.15
    w_delta: 0.001
    keep_plans: 32
    orphan_plans: 4     # plans whose results are held while their plan scene has not arrived (0 = none)
