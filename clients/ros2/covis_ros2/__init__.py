"""covis_ros2: the ROS 2 bridge of covisd (bridge.py) and its ROS-free parts: the frame
conversion to REP 103 (frames.py), network time to ROS time and reconnect backoff
(timebase.py), per-peer link state (links.py)."""
