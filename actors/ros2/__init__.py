"""ROS 2's formats without a ROS install (layer 1): rosbag2 files, JointState CDR, the
states of a live topic, and rmw_zenoh's keys and attachments. It imports the schema only."""
