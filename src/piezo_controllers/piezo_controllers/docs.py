"""Reference tables for the README, generated from the code: ``python -m piezo_controllers.docs``.

The topic table comes from :mod:`piezo_msgs_py.topics`, the parameter tables from each node's
parameter specs, so the README cannot silently drift from what the nodes declare (a test
checks that every parameter name appears in README.md).
"""
from __future__ import annotations

from piezo_msgs_py.topics import markdown_table


def node_specs() -> dict:
    """Parameter specs of every node, by executable name."""
    from piezo_stage_sim.parameters import plant_specs

    from .parameters import ADAPTIVE_SPECS, FEEDFORWARD_SPECS, TRAJECTORY_SPECS
    return {'dahl_plant': plant_specs('paper'), 'trajectory_generator': TRAJECTORY_SPECS,
            'adaptive_dither_pid': ADAPTIVE_SPECS,
            'inverse_dahl_feedforward': FEEDFORWARD_SPECS}


def _range(spec) -> str:
    """Allowed strings, or the range (``)`` an open bound; at the default command rate where
    it follows the rate), then any rule involving other parameters."""
    if spec.choices:
        text = ', '.join(spec.choices)
    elif spec.low is None and spec.high is None:
        text = ''
    else:
        text = (f'{"(" if spec.low_open else "["}{spec.low:g}, '
                f'{spec.high:g}{")" if spec.high_open else "]"}')
    return '; '.join(t for t in (text, spec.constraint) if t)


def parameter_tables() -> str:
    """One Markdown table per node: name, default, meaning [unit], range, live."""
    out = []
    for node, specs in node_specs().items():
        out += [f'`{node}`', '', '| parameter | default | meaning [unit] | range | live |',
                '|---|---|---|---|---|']
        for s in specs:
            out.append(f'| `{s.name}` | `{s.default!r}` | {s.description} | {_range(s)} | '
                       f'{"no (read-only)" if s.read_only else "yes"} |')
        out.append('')
    return '\n'.join(out)


BEGIN = '<!-- parameter-tables:begin -->'
END = '<!-- parameter-tables:end -->'


def with_tables(readme: str) -> str:
    """Return ``readme`` with the generated parameter tables between the markers."""
    head, rest = readme.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    return f'{head}{BEGIN}\n{parameter_tables()}\n{END}{tail}'


if __name__ == '__main__':
    import sys
    if len(sys.argv) == 3 and sys.argv[1] == '--write':
        from pathlib import Path
        path = Path(sys.argv[2])
        path.write_text(with_tables(path.read_text()))
    else:
        print(markdown_table())
        print()
        print(parameter_tables())
