"""The GCS 2.0 codec (``piezo_gcs.protocol``): command split, replies, error codes, arrays."""
import pytest

from piezo_gcs.protocol import (
    error_text,
    ERRORS,
    format_array,
    format_reply,
    GcsError,
    parse_array,
    parse_items,
    parse_number,
    ProtocolError,
    reply_complete,
    split_command,
    STOP_BYTE,
)


def test_split_command_upper_cases_the_mnemonic_and_keeps_the_arguments():
    assert split_command('mov 1 2.5  2 -3\n') == ('MOV', ['1', '2.5', '2', '-3'])
    assert split_command('ERR?') == ('ERR?', [])
    with pytest.raises(GcsError) as exc:
        split_command('   ')
    assert exc.value.code == 1


def test_a_multi_line_reply_marks_every_line_but_the_last_with_a_space():
    text = format_reply([('1', 0.5), ('2', -1)])
    assert text == '1=0.5 \n2=-1\n'
    assert reply_complete(text) and not reply_complete('1=0.5 \n')
    assert not reply_complete('1=0.5')
    assert format_reply([('1', 1)]) == '1=1\n'
    with pytest.raises(ValueError):
        format_reply([])


def test_parse_items_reads_keys_with_spaces_and_refuses_other_lines():
    assert parse_items('1 0x07000300=50 \n2 0x07000300=40\n') == {
        '1 0x07000300': '50', '2 0x07000300': '40'}
    for bad in ('1=2 \nnonsense\n', '=5\n', 'garbage\n'):
        with pytest.raises(ProtocolError):
            parse_items(bad)


@pytest.mark.parametrize('value', ['nan', 'inf', '-inf', 'abc', '', '1,5'])
def test_parse_number_refuses_what_is_not_a_finite_number(value):
    with pytest.raises(ProtocolError):
        parse_number(value, 'x')


def test_parse_number_reads_reals():
    assert parse_number('-1.5e-3', 'x') == -1.5e-3


def test_error_codes_have_meanings_and_unknown_codes_say_so():
    assert error_text(0) == '0: no error'
    assert error_text(73).startswith('73: ') and 'silent' in error_text(73)
    assert error_text(79).startswith('79: open-loop')
    assert error_text(9999) == '9999: unknown error code'
    for code in (1, 2, 3, 5, 7, 10, 15, 17, 54, 210, 211, 212):
        assert code in ERRORS
    err = GcsError(5, 'MOV')
    assert err.code == 5 and '5: unallowable' in str(err) and 'MOV' in str(err)
    assert STOP_BYTE == bytes([24])


def test_a_gcs_array_round_trips_through_format_and_parse():
    header = {'TYPE': 1, 'SEPARATOR': 32, 'DIM': 2, 'SAMPLE_TIME': 0.001, 'NDATA': 3}
    rows = [[0.0, 1.5], [-2.25, 1e-9], [123456.789, -0.5]]
    text = format_array(header, rows)
    lines = text.split('\n')
    assert lines[-1] == '' and all(line.endswith(' ') for line in lines[:-2])
    assert not lines[-2].endswith(' ') and '# END_HEADER ' in text
    head, back = parse_array(text, 2)
    assert head['NDATA'] == '3' and head['SAMPLE_TIME'] == '0.001'
    assert back == rows


def test_an_empty_array_has_a_header_only():
    text = format_array({'NDATA': 0}, [])
    assert parse_array(text, 3) == ({'NDATA': '0'}, [])


@pytest.mark.parametrize('text', [
    '# NDATA = 1 \n1 2\n',                       # no END_HEADER
    'x = 1 \n# END_HEADER \n1 2\n',               # header line without #
    '# END_HEADER \n1 2 3\n',                     # wrong width
    '# END_HEADER \n1 nan\n',                     # not finite
    '# NDATA = 2 \n# END_HEADER \n1 2\n',         # NDATA disagrees
])
def test_a_malformed_array_is_a_protocol_error(text):
    with pytest.raises(ProtocolError):
        parse_array(text, 2)
