# Gains of the admittance model, eqs 8 and 15 (incision_planner.core.admittance.AdmittanceGains).
float64 a
float64 k1
float64 k2
float64 d1
float64 d2
