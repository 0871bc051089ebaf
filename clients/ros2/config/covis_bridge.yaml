# Parameters of the covis ROS 2 bridge (covis_ros2/bridge.py); `/**` matches the node in any
# namespace. The launch file sets `frame_prefix` from its `robot` argument.
/**:
  ros__parameters:
    # covisd's local API socket (the user needs the socket's group, `covis` by default).
    socket: /run/covisd/covisd.sock
    # Prepended to every frame id this node names, e.g. "robot1/": eight robots never share one.
    frame_prefix: ""
    # This robot's body frame (REP 103: x forward, y left, z up).
    base_frame: base_link
    # A peer's base_link as estimated by this robot; {peer} is its covis node id.
    peer_frame: "covis_peer_{peer}"
    # The camera's pose in base_frame: metres, and roll/pitch/yaw in radians of a frame whose
    # x is the optical axis and z the camera's up (the peers are assumed mounted alike).
    camera_to_base:
      translation: [0.0, 0.0, 0.0]
      rpy: [0.0, 0.0, 0.0]
    # QoS of the pose topics: reliable | best_effort, and the keep-last depth.
    qos:
      reliability: reliable
      depth: 10
    # TF from base_frame to each peer_frame (needs tf2_ros).
    publish_tf: true
    # covisd's bird's-eye view (needs `bev_model` and `bevdec_model` in covisd's [inference];
    # without them no grid comes) as nav_msgs/OccupancyGrid on `topic`, in base_frame (REP 103:
    # a cell ahead is +x, to the left +y), occupancy round(100 * sigmoid(logit)), stamped at
    # the capture time like the poses, with the pose topics' QoS.
    bev:
      enabled: true
      topic: covis/bev
    # Camera to embedding (off while `model` is empty): the `enc` ONNX model, the model id the
    # team's embeddings carry (docs/models.md, "One model per team"), the sensor_msgs/Image
    # topic, and onnxruntime's providers in order of preference (a GPU robot:
    # [TensorrtExecutionProvider, CUDAExecutionProvider, CPUExecutionProvider]).
    encoder:
      model: ""
      model_id: oyu1brtpe18
      image_topic: camera/image_raw
      providers: [CPUExecutionProvider]
    # Seconds between polls of covisd's status and peer table (link state, diagnostics).
    poll_period_s: 1.0
