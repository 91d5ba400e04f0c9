"""The graph's Fast DDS profile and the restart delay derived from it (no ROS needed)."""
from piezo_msgs_py import ros_util


def test_the_graph_profile_sets_a_short_lease_and_the_restart_waits_it_out(tmp_path):
    assert ros_util.fastdds_profile().is_file()
    assert ros_util.participant_lease_s({}) == 3.0
    assert ros_util.restart_delay({}) == 3.5
    env = ros_util.use_graph_profile({})
    assert env[ros_util.FASTDDS_PROFILE_ENV] == str(ros_util.fastdds_profile())


def test_a_labs_own_profile_wins_and_its_lease_is_read(tmp_path):
    own = tmp_path / 'lab.xml'
    own.write_text('<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">'
                   '<profiles><participant profile_name="p" is_default_profile="true"><rtps>'
                   '<builtin><discovery_config><leaseDuration><sec>7</sec>'
                   '<nanosec>250000000</nanosec></leaseDuration></discovery_config></builtin>'
                   '</rtps></participant></profiles></dds>')
    env = ros_util.use_graph_profile({ros_util.FASTDDS_PROFILE_ENV: str(own)})
    assert env[ros_util.FASTDDS_PROFILE_ENV] == str(own)
    assert ros_util.participant_lease_s(env) == 7.25
    # a profile without a lease, or none readable: Fast DDS's default 20 s
    (tmp_path / 'bare.xml').write_text('<dds/>')
    assert ros_util.participant_lease_s(
        {ros_util.FASTDDS_PROFILE_ENV: str(tmp_path / 'bare.xml')}) == 20.0
    assert ros_util.restart_delay(
        {ros_util.FASTDDS_PROFILE_ENV: str(tmp_path / 'missing.xml')}) == 20.5
