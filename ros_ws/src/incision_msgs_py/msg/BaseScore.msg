# One base of the base-placement study's answer (plan.json bases.bases[b]): every candidate seen from it.
incision_msgs_py/BasePose base
bool unreachable                       # every candidate is unreachable or fails its IK from this base
int32 optimal_candidate_id             # the least F from this base (-1: no candidate feasible)
float64[] f                            # F of each candidate from this base, by candidate_id, dimensionless
                                       # (NaN: excluded)
string[] reason                        # each candidate's outcome label (Outcome: "feasible", "ik_failed", ...)
