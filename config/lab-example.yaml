# A real lab: four Crazyflie 2.1 with Flow deck v2 on one Crazyradio (PA or 2.0), and a
# Turtlebot3 Burger running rosbridge (ros2 launch rosbridge_server rosbridge_websocket_launch.xml).
#
#   gs fly --config config/lab-example.yaml --fail-at 15 --duration 40
#
# Radio budget: each Crazyflie here gets 20 setpoint packets/s up and ~30 log packets/s down
# (state at 20 Hz, battery/supervisor at 5-10 Hz) plus link keep-alives. A Crazyradio carries
# roughly 300-400 packets/s in total with cflib today, so 3-5 Crazyflies per radio at 20 Hz is the
# practical limit; for more, add a second Crazyradio (radio://1/...) on another channel.
# Channels: pick 2 MHz-spaced channels away from the lab's Wi-Fi (e.g. 80 = 2480 MHz is above
# Wi-Fi channel 13); all four Crazyflies below share channel 80 at 2M and differ by address.
# Every Crazyflie must have its address and channel set beforehand (cfclient: Connect > Configure 2.x).
version: 1
name: lab-example
description: Four Crazyflies with Flow decks on one Crazyradio track a Turtlebot3 Burger over rosbridge.

uavs:
  # Starting positions are measured on the floor in the world frame (x, y, z), each Crazyflie
  # facing +x (initial_yaw_deg 0). The driver writes them to kalman.initialX/Y/Z/Yaw and resets the
  # estimator, so every Flow-deck estimate starts in the shared world frame (it drifts apart
  # slowly: keep flights short and spacing generous).
  cf1: {uri: "radio://0/80/2M/E7E7E7E701", initial_pos_m: [-0.6, -0.9, 0.0]}
  cf2: {uri: "radio://0/80/2M/E7E7E7E702", initial_pos_m: [0.0, -0.9, 0.0]}
  cf3: {uri: "radio://0/80/2M/E7E7E7E703", initial_pos_m: [0.6, -0.9, 0.0]}
  cf4: {uri: "radio://0/80/2M/E7E7E7E704", initial_pos_m: [0.0, -1.5, 0.0]}

controller:
  altitude_m: 0.5            # Flow deck: 0.3-1.5 m; higher loses flow quality over dark floors

mission:
  duration_s: 40.0

target:
  source: "ws://turtlebot3.local:9090"   # the Turtlebot3's rosbridge: its hostname or address on your lab network
  topic: /odom
  odom_origin_in_world: [0.0, 0.0, 0.0]   # where the robot's odom frame sits in the world [x_m, y_m, yaw_deg]
  drive: cmd_vel             # gs drives the robot along target.profile over /cmd_vel, as the paper's lab did
  cmd_vel_type: geometry_msgs/Twist   # geometry_msgs/TwistStamped on ROS 2 Jazzy
  profile: lab
