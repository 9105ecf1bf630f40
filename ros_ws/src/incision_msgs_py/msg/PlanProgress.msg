std_msgs/Header header
string plan_id
uint32 done
uint32 total
uint32 workers
float64 elapsed_s                      # since the plan started, s
float64 eta_s                          # estimated s left (elapsed / done x jobs left; -1 before the first
                                       # result); total counts the nominal candidates and every study job of the call
