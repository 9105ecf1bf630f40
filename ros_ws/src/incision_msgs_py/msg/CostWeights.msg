# Weights of the cost (eqs 22, 23). The paper's values: w_x = 10, w_tau = 2, w_a = 0.15, w_delta = 0.001.
float64 w_x
float64 w_tau
float64 w_a
float64 w_delta
# Weights by name (the metric table's): they override the fields above, and carry any weight the table adds.
string[] names
float64[] values
