"""The docs pages' reference tables, generated from the code: ``python -m piezo_lab.docs``.

The topic table comes from :mod:`piezo_msgs_py.topics`, the parameter tables from each node's
parameter specs, the sweep parameter table from :mod:`piezo_lab.sweep.spec`, so the docs cannot
silently drift from the code. Each table sits between a pair of markers in its page
(``docs/node-graph.md``: parameter tables; ``docs/topics.md``: topic table;
``docs/command-line.md``: sweep parameters); ``tests/tooling/test_docs.py`` fails when a table
is stale.

    python -m piezo_lab.docs                  # print both tables
    python -m piezo_lab.docs --write-docs     # rewrite them in docs/ (from the checkout)
    python -m piezo_lab.docs --check-docs     # exit 1 if a page's table is stale
    python -m piezo_lab.docs --write PAGE.md  # rewrite the tables one page has
"""
from __future__ import annotations

from pathlib import Path
import sys

from piezo_msgs_py.topics import markdown_table, sample_block_table


def node_specs() -> dict:
    """Parameter specs of every node, by executable name."""
    from piezo_controllers.parameters import ADAPTIVE_SPECS, FEEDFORWARD_SPECS, TRAJECTORY_SPECS
    from piezo_gcs.parameters import bridge_specs
    from piezo_stage_sim.parameters import plant_specs

    from .live_feed import LIVE_VIEW_SPECS
    return {'dahl_plant': plant_specs('paper'), 'trajectory_generator': TRAJECTORY_SPECS,
            'adaptive_dither_pid': ADAPTIVE_SPECS,
            'inverse_dahl_feedforward': FEEDFORWARD_SPECS, 'gcs_bridge': bridge_specs(),
            'live_view': LIVE_VIEW_SPECS}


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
TOPICS_BEGIN = '<!-- topic-table:begin -->'
TOPICS_END = '<!-- topic-table:end -->'

SWEEP_BEGIN = '<!-- sweep-parameters:begin -->'
SWEEP_END = '<!-- sweep-parameters:end -->'
MARKERS = ((BEGIN, END), (TOPICS_BEGIN, TOPICS_END), (SWEEP_BEGIN, SWEEP_END))


def sweep_parameter_table() -> str:
    """The inputs a sweep point may set (:data:`piezo_lab.sweep.spec.PARAMETERS`)."""
    from .sweep.spec import PARAMETERS
    out = ['| parameter | meaning [unit] | values |', '|---|---|---|']
    for name, p in PARAMETERS.items():
        if p.choices:
            values = ', '.join(p.choices)
        elif name == 'noise_seed':
            values = 'integer >= 0, or point'
        elif p.integer:
            values = 'integer >= 0'
        elif p.low is not None:
            values = f'number {">" if p.low_open else ">="} {p.low:g}'
        else:
            values = 'number'
        out.append(f'| `{name}` | {p.doc} | {values} |')
    return '\n'.join(out)


DOCS_PAGES = {'node-graph.md': (BEGIN,), 'topics.md': (TOPICS_BEGIN,),
              'command-line.md': (SWEEP_BEGIN,)}
"""The pages under ``docs/`` that hold generated tables, and the tables each must hold."""


def _generated(begin: str) -> str:
    if begin == SWEEP_BEGIN:
        return sweep_parameter_table()
    if begin == BEGIN:
        return parameter_tables()
    return (markdown_table() + '\n\nThe fields every sample block has (one point per period, '
            'in time order):\n\n' + sample_block_table())


def _replace(text: str, begin: str, end: str, body: str) -> str:
    head, rest = text.split(begin, 1)
    if end not in rest:
        raise ValueError(f'{begin} without {end}')
    _, tail = rest.split(end, 1)
    return f'{head}{begin}\n{body}\n{end}{tail}'


def with_tables(text: str) -> str:
    """Return ``text`` with every generated table it has markers for brought up to date."""
    for begin, end in MARKERS:
        if begin in text:
            text = _replace(text, begin, end, _generated(begin))
    return text


def docs_dir() -> Path:
    """``docs/`` of the checkout this module runs from, else of the current directory."""
    here = Path(__file__).resolve().parents[3] / 'docs'
    return here if here.is_dir() else Path.cwd() / 'docs'


def stale_pages(docs: Path | None = None) -> list[str]:
    """Names of the generated pages whose tables (or markers) are not current."""
    docs = docs or docs_dir()
    stale = []
    for name, begins in DOCS_PAGES.items():
        text = (docs / name).read_text()
        if any(b not in text for b in begins) or with_tables(text) != text:
            stale.append(name)
    return stale


def write_docs(docs: Path | None = None) -> list[Path]:
    """Rewrite the generated tables of every page in :data:`DOCS_PAGES`; return the pages."""
    docs = docs or docs_dir()
    pages = []
    for name, begins in DOCS_PAGES.items():
        path = docs / name
        text = path.read_text()
        missing = [b for b in begins if b not in text]
        if missing:
            raise ValueError(f'{path}: no {", ".join(missing)} marker')
        path.write_text(with_tables(text))
        pages.append(path)
    return pages


def main(argv: list[str]) -> int:
    if len(argv) == 2 and argv[0] == '--write':
        path = Path(argv[1])
        text = path.read_text()
        if not any(begin in text for begin, _ in MARKERS):
            print(f'docs: {path} has no table markers', file=sys.stderr)
            return 2
        path.write_text(with_tables(text))
        return 0
    if argv == ['--write-docs']:
        for path in write_docs():
            print(f'docs: wrote {path}')
        return 0
    if argv == ['--check-docs']:
        stale = stale_pages()
        for name in stale:
            print(f'docs: docs/{name} is stale (python -m piezo_lab.docs --write-docs)',
                  file=sys.stderr)
        return 1 if stale else 0
    if argv:
        print(__doc__.split('\n\n', 2)[2].rstrip(), file=sys.stderr)
        return 2
    print(markdown_table())
    print()
    print(parameter_tables())
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
