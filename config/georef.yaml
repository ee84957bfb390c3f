# Parameters of the georef_refiner node (ROS 2 params-file format).
#   georef node --params config/georef.yaml
#   ros2 param set /georef_refiner iterations 2      # while it runs
# A namespaced node (e.g. /robot/georef_refiner) needs the key `/**/georef_refiner:`.
georef_refiner:
  ros__parameters:
    iterations: 4              # 1..10, applies from the next frame
    model_path: config/models/georef.safetensors
    step_gains: true           # the fitted step gains and alignment shares beside the model; false: the paper's loop
    num_points: 128            # must match the network (compact: 128, paper: 512)
    max_batch: 16              # detections per network call
    queue_depth: 2             # paired frames waiting for the worker
    frame_policy: latest       # latest | all
    pair_timeout_ms: 500       # wait for a frame's other messages
    input_qos: reliable        # sensor_data | reliable | best_effort (restart to change)
    output_qos: reliable
    diagnostics_period: 1.0    # seconds
    seed: 0
    tracking: false            # refine clouds without detection from their id's last pose
    track_max_age_ms: 500      # a track older than this is lost (TRACK_LOST)
    track_min_fit: 0.25        # fit inlier fraction under this ends a track (TRACK_LOST)
    track_iterations: 1        # refinement steps of a cloud seeded from its track
    shapes_dir: config/priors/shapes   # instance shapes the final alignment also fits (camera, laptop)
    priors:
      bottle: config/priors/bottle.ply
      bowl: config/priors/bowl.ply
      camera: config/priors/camera.ply
      can: config/priors/can.ply
      laptop: config/priors/laptop.ply
      mug: config/priors/mug.ply
