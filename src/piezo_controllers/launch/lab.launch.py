"""Launch the piezo stage graph: ``ros2 launch piezo_controllers lab.launch.py``.

Arguments: ``profile`` (paper | lab: the parameter files config/<profile>.yaml of
piezo_stage_sim and piezo_controllers), ``mode`` (realtime | lockstep; lockstep nodes other
than the plant use sim time from the plant's /clock), ``record`` (true: also run
bag_recorder), ``composed`` (true: the three controllers in one ``composed_graph`` process,
one executor, its nodes on the wall clock; the stage keeps a process of its own),
``stage`` (sim: ``dahl_plant``; emulator: ``gcs_emulator`` on ``port`` and ``gcs_bridge`` to
it, real time only; hardware: ``gcs_bridge`` to a real controller at ``host``:``port``).
This is the ROS-install twin of ``piezo-lab up`` (which runs without ros2 launch).
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition, UnlessCondition
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution, PythonExpression
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

CONTROLLERS = ('trajectory_generator', 'adaptive_dither_pid', 'inverse_dahl_feedforward')


def generate_launch_description():
    """Four nodes (and optionally the recorder) with the profile's parameter files."""
    profile = LaunchConfiguration('profile')
    mode = LaunchConfiguration('mode')
    record = LaunchConfiguration('record')
    composed = LaunchConfiguration('composed')
    stage = LaunchConfiguration('stage')
    host = LaunchConfiguration('host')
    port = LaunchConfiguration('port')
    sim_time = PythonExpression(["'", mode, "' == 'lockstep'"])

    def params(package):
        # <share>/config/<profile>.yaml. Jazzy's PathJoinSubstitution takes a flat list (a
        # nested [profile, '.yaml'] raises TypeError there): join the directory and the
        # profile, then append the suffix (a list of substitutions is concatenated).
        return [PathJoinSubstitution([FindPackageShare(package), 'config', profile]), '.yaml']

    controllers = params('piezo_controllers')
    separate = UnlessCondition(composed)
    sim = PythonExpression(["'", stage, "' == 'sim'"])
    gcs = PythonExpression(["'", stage, "' != 'sim'"])
    emulated = PythonExpression(["'", stage, "' == 'emulator'"])
    nodes = [
        Node(package='piezo_stage_sim', executable='dahl_plant', name='dahl_plant',
             output='screen', parameters=[params('piezo_stage_sim'), {'mode': mode}],
             condition=IfCondition(sim)),
        # a GCS controller's emulator: a TCP server, not a ROS node (it ignores --ros-args)
        Node(package='piezo_gcs', executable='gcs_emulator', output='screen',
             arguments=['--port', port, '--profile', profile],
             condition=IfCondition(emulated)),
        Node(package='piezo_gcs', executable='gcs_bridge', name='gcs_bridge', output='screen',
             parameters=[params('piezo_gcs'), {'host': host, 'port': port}],
             condition=IfCondition(gcs)),
    ]
    for executable in CONTROLLERS:
        nodes.append(Node(package='piezo_controllers', executable=executable, name=executable,
                          output='screen', condition=separate,
                          parameters=[controllers, {'mode': mode, 'use_sim_time': sim_time}]))
    # no name=: it would rename every node of the process; the files' sections are per node
    nodes.append(Node(package='piezo_controllers', executable='composed_graph', output='screen',
                      arguments=['--nodes', ','.join(CONTROLLERS)],
                      parameters=[controllers, {'mode': mode}],
                      condition=IfCondition(composed)))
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
        DeclareLaunchArgument('composed', default_value='false', choices=['true', 'false'],
                              description='run the three controllers in one composed_graph '
                                          'process (the stage keeps its own)'),
        DeclareLaunchArgument('stage', default_value='sim',
                              choices=['sim', 'emulator', 'hardware'],
                              description='sim: dahl_plant; emulator: gcs_emulator + '
                                          'gcs_bridge; hardware: gcs_bridge to host:port '
                                          '(both real time only)'),
        DeclareLaunchArgument('host', default_value='127.0.0.1',
                              description="the GCS controller's address (stage hardware)"),
        DeclareLaunchArgument('port', default_value='50000',
                              description="the GCS controller's (or emulator's) TCP port"),
        *nodes,
    ])
