# The segmented clouds of all objects detected in one camera frame.
#
# header.stamp equals the stamp of the frame's vision_msgs/Detection3DArray.

std_msgs/Header header

# One entry per detection, matched by id.
ObjectCloud[] clouds
