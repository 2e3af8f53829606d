"""ROS 2 output of a run, for RViz, Foxglove, Lichtblick, PlotJuggler and `ros2 bag play` (docs/ros2.md).

An observer like the monitor: what it publishes comes from the world's ground truth and the robots'
reports, never from agent code. frames.py turns a run (live, or a finished run's folder) into frames,
messages.py a frame into ROS messages (the definitions, CDR and type hashes are rosbags'), mcap.py the
frames into an MCAP recording. Needs the optional extra `ros` (`pip install -e '.[ros]'`).
"""
