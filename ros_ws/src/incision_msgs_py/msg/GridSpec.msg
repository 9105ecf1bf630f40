# A rectangular grid of candidate incision points (generalises eq 28):
#   p(i, j) = origin + step * (i * axis_1 + j * axis_2),  i in [i_min, i_max], j in [j_min, j_max]
# The paper's grid: origin = p_u, step = 0.01, axis_1 = (0, 1, 0), axis_2 = (0, 0, 1), i in [1, 10], j in [1, 6].
geometry_msgs/Point origin
geometry_msgs/Vector3 axis_1
geometry_msgs/Vector3 axis_2
float64 step
int32 i_min
int32 i_max
int32 j_min
int32 j_max
