# One obstacle's true state at the enclosing header's stamp. Pose and velocity in the world frame.
uint8 CIRCLE=0
uint8 BOX=1
uint8 SEGMENT=2

uint32 id
uint8 kind
bool dynamic
float32 x
float32 y
float32 yaw
float32 size_x
float32 size_y
float32 vx
float32 vy
float32 visible_fraction
# The object this row is a part of: the id of its object's first row, so a one-piece
# obstacle has object_id == id and a mesh's convex POLYGON pieces share one. Since 1.3.0.
uint32 object_id  # since 1.3.0
