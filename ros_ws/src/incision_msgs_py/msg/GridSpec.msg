# A rectangular grid of candidate incision points (generalises eq 28):
#   p(i, j) = origin + step * (i * axis_1 + j * axis_2),  i in [i_min, i_max], j in [j_min, j_max]
# The paper's grid: origin = p_u, step = 0.01, axis_1 = (0, 1, 0), axis_2 = (0, 0, 1), i in [1, 10], j in [1, 6].
geometry_msgs/Point origin             # p(0, 0), base frame, m
geometry_msgs/Vector3 axis_1           # unit direction of i, base frame (m per m)
geometry_msgs/Vector3 axis_2           # unit direction of j, base frame (m per m)
float64 step                           # spacing of the points, m
int32 i_min
int32 i_max
int32 j_min
int32 j_max
