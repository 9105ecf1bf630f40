std_msgs/Header header
string plan_id
uint32 done
uint32 total
uint32 workers
float64 elapsed_s
