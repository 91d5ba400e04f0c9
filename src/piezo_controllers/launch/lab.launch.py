"""Launch the piezo stage graph: ``ros2 launch piezo_controllers lab.launch.py``.

Arguments: ``profile`` (paper | lab: the parameter files config/<profile>.yaml of
piezo_stage_sim and piezo_controllers), ``mode`` (realtime | lockstep; lockstep nodes other
than the plant use sim time from the plant's /clock), ``record`` (true: also run
bag_recorder). This is the ROS-install twin of ``piezo-lab up`` (which runs without ros2
launch).
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution, PythonExpression
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare


def generate_launch_description():
    """Four nodes (and optionally the recorder) with the profile's parameter files."""
    profile = LaunchConfiguration('profile')
    mode = LaunchConfiguration('mode')
    record = LaunchConfiguration('record')
    sim_time = PythonExpression(["'", mode, "' == 'lockstep'"])

    def params(package):
        return PathJoinSubstitution([FindPackageShare(package), 'config',
                                     [profile, '.yaml']])

    controllers = params('piezo_controllers')
    nodes = [
        Node(package='piezo_stage_sim', executable='dahl_plant', name='dahl_plant',
             output='screen', parameters=[params('piezo_stage_sim'), {'mode': mode}]),
    ]
    for executable in ('trajectory_generator', 'adaptive_dither_pid',
                       'inverse_dahl_feedforward'):
        nodes.append(Node(package='piezo_controllers', executable=executable, name=executable,
                          output='screen',
                          parameters=[controllers, {'mode': mode, 'use_sim_time': sim_time}]))
    nodes.append(Node(package='piezo_msgs_py', executable='bag_recorder', name='bag_recorder',
                      output='screen', condition=IfCondition(record)))
    return LaunchDescription([
        DeclareLaunchArgument('profile', default_value='paper', choices=['paper', 'lab'],
                              description='parameter profile (spec section 6)'),
        DeclareLaunchArgument('mode', default_value='realtime',
                              choices=['realtime', 'lockstep'],
                              description='realtime: 1 kHz wall clock; lockstep: the plant '
                                          'advances on each command and publishes /clock'),
        DeclareLaunchArgument('record', default_value='false', choices=['true', 'false'],
                              description='also record a bag with bag_recorder'),
        *nodes,
    ])
