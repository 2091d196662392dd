# A real robot's bag, as a TurtleBot3 under ROS 2 records it: only facts about the robot
# and its bag (topic and frame names), no tuning. Everything else is the defaults, which
# read what they need (scan spacing, range, noise) from the data.
#   pcslam slam my_bag/ -c configs/turtlebot3.yaml -o out/
# The same with flags: --scan-topic /scan --odom-topic /odom --base-frame base_footprint
dataset:
  topics:
    scan_horizontal: /scan
    odom: /odom
  frames:
    odom: odom
    base: base_footprint
