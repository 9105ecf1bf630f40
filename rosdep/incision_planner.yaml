# rosdep keys of the incision planner's dependencies that ros/rosdistro does not define (checked against
# rosdistro's rosdep/python.yaml and base.yaml). Use: README "Dependencies with rosdep"; in short
#   echo "yaml file://$PWD/rosdep/incision_planner.yaml" | sudo tee /etc/ros/rosdep/sources.list.d/50-incision-planner.list
#   rosdep update && rosdep install --from-paths ros_ws/src --ignore-src -y
# pip keys install the newest release; the versions the project tests are pinned in requirements/requirements.txt.

# MCAP bags (bag/reader.py, bag/writer.py). Neither Debian nor Ubuntu package it; rosdistro's
# mcap-ros2-support key would pull it in, with a ROS 2 decoder the package does not use.
python3-mcap-pip:
  debian:
    pip:
      packages: [mcap]
  fedora:
    pip:
      packages: [mcap]
  osx:
    pip:
      packages: [mcap]
  ubuntu:
    pip:
      packages: [mcap]

# The Franka Panda URDF (`robot: panda`): core/robots.py finds the wheel's cmeel.prefix/share/example-robot-data.
# Not released into ROS 2 Jazzy (robotpkg ships it, in another layout).
python3-example-robot-data-pip:
  debian:
    pip:
      packages: [example-robot-data]
  fedora:
    pip:
      packages: [example-robot-data]
  osx:
    pip:
      packages: [example-robot-data]
  ubuntu:
    pip:
      packages: [example-robot-data]

# Clinical inputs: NIfTI label maps.
python3-nibabel:
  debian: [python3-nibabel]
  fedora:
    pip:
      packages: [nibabel]
  osx:
    pip:
      packages: [nibabel]
  ubuntu: [python3-nibabel]

# Clinical inputs: NRRD volumes and 3D Slicer .seg.nrrd (module `nrrd`).
python3-pynrrd-pip:
  debian:
    pip:
      packages: [pynrrd]
  fedora:
    pip:
      packages: [pynrrd]
  osx:
    pip:
      packages: [pynrrd]
  ubuntu:
    pip:
      packages: [pynrrd]

