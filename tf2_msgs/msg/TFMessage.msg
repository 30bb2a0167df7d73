# Transforms between coordinate frames (the /tf and /tf_static topics).
geometry_msgs/TransformStamped[] transforms
