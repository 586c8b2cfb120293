# The convex footprints of the POLYGON obstacles (Obstacle.kind 3) at header.stamp (the paired
# scan's stamp), world frame. Polygon i belongs to the obstacle with id obstacle_id[i] and has
# vertex_count[i] >= 3 vertices, counter-clockwise; the vertices of all polygons follow one
# another in x[] and y[]. Since schema 1.2.0.
std_msgs/Header header
uint32[] obstacle_id
uint32[] vertex_count
float32[] x
float32[] y
