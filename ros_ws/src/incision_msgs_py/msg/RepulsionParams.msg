# Repulsion barrier, eqs 18-19 (incision_planner.core.proximity.RepulsionParams).
float64 d_c                            # critical distance, m
float64 d_0                            # barrier width, m
float64 k_rep
