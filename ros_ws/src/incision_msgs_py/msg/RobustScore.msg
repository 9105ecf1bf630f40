# One studied candidate of the uncertainty study (plan.json uncertainty.candidates[i]). F statistics are over
# its feasible draws (NaN when it has none).
uint32 candidate_id
uint32 draws                           # draws run for it
float64 p_feasible                     # fraction of its draws that stayed feasible, dimensionless (0..1)
float64 f_mean                         # mean F, dimensionless
float64 f_p90                          # 90th-percentile F, dimensionless
float64 f_worst                        # greatest F, dimensionless
float64 worst_min_distance_m           # least distance of a tool link to the forbidden region over its draws, m
                                       # (NaN: no draw reached the anatomy check)
float64 f_nominal                      # its F in the nominal plan, dimensionless (NaN: excluded)
