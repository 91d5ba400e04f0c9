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


def test_shm_clean_removes_only_files_no_process_holds(tmp_path):
    import fcntl

    from piezo_msgs_py.shm import clean_left_behind
    dead, live = 'fastrtps_0123456789abcdef', 'fastrtps_fedcba9876543210'
    for name in (dead, live, 'fastrtps_port7413', 'other_file'):
        (tmp_path / name).write_bytes(b'x')
    for lock in (f'{dead}_el', f'{live}_el', 'fastrtps_port7413_el'):
        (tmp_path / lock).write_bytes(b'')
    (tmp_path / 'sem.fastrtps_port7413_mutex').write_bytes(b'')
    with open(tmp_path / f'{live}_el', 'ab') as held:  # a live process holds its lock
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        out = clean_left_behind(tmp_path)
    assert out == dict(segments_removed=1, ports_removed=1, in_use=1)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [live, f'{live}_el', 'other_file'])
