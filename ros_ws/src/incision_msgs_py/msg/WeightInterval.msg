# Over which factors of one weight the plan's optimum stays the optimum (plan.json weight_sensitivity[i]).
# A factor multiplies the weight's value; factors are dimensionless.
string weight                          # the weight's name (w_x, w_tau, w_a, w_delta, ...)
float64 value                          # its value in the plan, dimensionless
float64 factor_range_low               # the factor range studied (the request's weight_factor_low/high),
float64 factor_range_high              # dimensionless
float64 low_factor                     # the least factor at which the optimum holds (<= 1), dimensionless
float64 high_factor                    # the greatest (>= 1), dimensionless
int32 low_runner_up                    # the candidate that takes over below low_factor (-1: none in the range)
int32 high_runner_up                   # ... above high_factor (-1: none in the range)
