# The segmented point cloud of one detected object.
#
# Pairs with the Detection3D whose `id` equals `id` (same header stamp as the
# surrounding ObjectCloudArray and the Detection3DArray).

# The detection id (vision_msgs/Detection3D.id) this cloud belongs to.
string id

# The object's observed points in the camera frame, metres. Needs float32 or
# float64 fields named x, y and z; other fields are ignored.
sensor_msgs/PointCloud2 cloud
