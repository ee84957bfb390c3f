# The outcome of refining one detection (published for every detection,
# failures included).

# Status codes.
uint8 OK = 0
uint8 EMPTY_CLOUD = 1
uint8 UNKNOWN_CLASS = 2
uint8 BAD_POSE = 3
uint8 BAD_SIZE = 4
uint8 NO_CLOUD = 5
uint8 NO_DETECTION = 6
uint8 MALFORMED_CLOUD = 7
uint8 TIMEOUT = 8
uint8 DROPPED = 9
uint8 NO_CAMERA_INFO = 10
uint8 INTERNAL = 11
uint8 TRACK_LOST = 12

# Where the refinement's initial estimate came from (`init_source`).
uint8 SOURCE_DETECTION = 0
uint8 SOURCE_TRACK = 1

# The header of the frame the detection came with.
std_msgs/Header header

# The detection id (vision_msgs/Detection3D.id), or the cloud's id for a
# cloud without a detection.
string id

# The class id as received (empty when unknown, e.g. a cloud without detection).
string class_id

# One of the constants above.
uint8 code

# Human-readable explanation; empty when code is OK.
string reason

# Refinement iterations run (0 when the detection was not refined).
uint32 iterations

# Pose change made by each iteration: rotation angle in degrees and
# translation distance in metres (both of length `iterations`).
float64[] rotation_change_deg
float64[] translation_change_m

# Wall time spent refining the frame's batch, shared by its detections.
builtin_interfaces/Duration elapsed

# SOURCE_DETECTION: the initial estimate is this frame's detection;
# SOURCE_TRACK: the id had no detection in this frame and was refined from its
# previous refined pose and size (tracking mode).
uint8 init_source

# Frames of this id since its last detection: 0 on a detection, 1 on the first
# tracked frame after it, and so on.
uint32 frames_since_detection

# Geometric consistency of the refined pose (not a probability): the fraction
# of the observed points within 1 cm of the category prior scaled and placed by
# the pose, and the mean distance of the observed points to it in metres (each
# capped at 3 cm). Both 0 when code is not OK.
float64 fit_inlier_fraction
float64 fit_mean_distance_m
