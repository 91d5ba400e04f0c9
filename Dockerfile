# The suite on the official ROS 2 Jazzy image, colcon-built, so that
#   docker build -t piezo-stage .
#   docker run --rm -it piezo-stage ros2 run piezo_stage_sim dahl_plant
# works like on a lab PC with a ROS install. (Not buildable on the CI machine: no Docker engine.)
FROM ros:jazzy-ros-base

SHELL ["/bin/bash", "-o", "pipefail", "-c"]

# Debian/Ubuntu packages for what package.xml lists, pip for what Ubuntu 24.04 lacks or has
# too old (numba, mcap, rosbags, dask, distributed), pinned like requirements.lock.
RUN apt-get update && apt-get install -y --no-install-recommends \
        python3-pip python3-numpy python3-scipy python3-matplotlib python3-yaml \
        ros-jazzy-rosbag2-storage-mcap ros-jazzy-launch-ros ros-jazzy-diagnostic-msgs \
    && rm -rf /var/lib/apt/lists/*
COPY requirements.lock /tmp/requirements.lock
RUN grep -E '^(numba|llvmlite|mcap|mcap-ros2-support|rosbags|lz4|zstandard|ruamel|dask|distributed)' \
        /tmp/requirements.lock > /tmp/extra.txt \
    && pip3 install --no-cache-dir --break-system-packages -r /tmp/extra.txt

WORKDIR /ws
COPY src/ src/
RUN source /opt/ros/jazzy/setup.bash \
    && colcon build --packages-select piezo_msgs_py piezo_stage_sim piezo_gcs piezo_controllers piezo_lab \
    && rm -rf build log

ENV NUMBA_CACHE_DIR=/tmp/numba-cache MPLBACKEND=Agg
RUN printf '#!/bin/bash\nsource /opt/ros/jazzy/setup.bash\nsource /ws/install/setup.bash\nexec "$@"\n' \
        > /entrypoint.sh && chmod +x /entrypoint.sh
ENTRYPOINT ["/entrypoint.sh"]
CMD ["ros2", "launch", "piezo_controllers", "lab.launch.py"]
