"""The docs are the code's: the generated tables in ``docs/`` are current, links resolve, the
README stays a short user guide whose layout table matches the tree.

Regenerate the tables with ``python -m piezo_lab.docs --write-docs`` when a parameter
or topic changes."""
from pathlib import Path
import re

import pytest

from piezo_lab import docs
from piezo_lab.docs import node_specs, with_tables
from piezo_msgs_py.topics import ALL_TOPICS, markdown_table, sample_block_table

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / 'README.md'
DOCS = ROOT / 'docs'
README_MAX_BYTES = 12_000
"""At most 12 KB, whichever way a KB is counted."""


def _between(text: str, begin: str, end: str) -> str:
    assert text.count(begin) == 1 and text.count(end) == 1, (begin, end)
    return text.split(begin, 1)[1].split(end, 1)[0]


def test_parameter_tables_in_docs_are_current():
    text = (DOCS / 'node-graph.md').read_text()
    assert with_tables(text) == text, 'stale: python -m piezo_lab.docs --write-docs'
    tables = _between(text, docs.BEGIN, docs.END)
    assert tables.strip() == docs.parameter_tables().strip()
    for node, specs in node_specs().items():
        assert f'`{node}`' in tables
        for spec in specs:
            assert f'| `{spec.name}` |' in tables, (node, spec.name)


def test_topic_table_in_docs_is_current():
    text = (DOCS / 'topics.md').read_text()
    assert with_tables(text) == text, 'stale: python -m piezo_lab.docs --write-docs'
    table = _between(text, docs.TOPICS_BEGIN, docs.TOPICS_END)
    assert table.strip().startswith(markdown_table() + '\n')
    assert table.strip().endswith(sample_block_table())
    for topic in ALL_TOPICS:
        assert f'| `{topic.name}` |' in table, topic.name


def test_sweep_parameter_table_in_docs_is_current():
    from piezo_lab.sweep.spec import PARAMETERS
    text = (DOCS / 'command-line.md').read_text()
    assert with_tables(text) == text, 'stale: python -m piezo_lab.docs --write-docs'
    table = _between(text, docs.SWEEP_BEGIN, docs.SWEEP_END)
    for name in PARAMETERS:
        assert f'| `{name}` |' in table, name


def test_generator_finds_the_pages_and_detects_staleness(tmp_path):
    assert docs.docs_dir() == DOCS
    assert docs.stale_pages() == []
    assert docs.main(['--check-docs']) == 0
    for name in docs.DOCS_PAGES:
        (tmp_path / name).write_text((DOCS / name).read_text())
    node_graph = tmp_path / 'node-graph.md'
    node_graph.write_text(node_graph.read_text().replace('| `x.M` |', '| `x.mass` |'))
    topics = tmp_path / 'topics.md'
    topics.write_text(topics.read_text().replace('| `state` |', '| `old_state` |', 1))
    assert sorted(docs.stale_pages(tmp_path)) == ['node-graph.md', 'topics.md']
    docs.write_docs(tmp_path)
    assert docs.stale_pages(tmp_path) == []
    assert node_graph.read_text() == (DOCS / 'node-graph.md').read_text()
    assert topics.read_text() == (DOCS / 'topics.md').read_text()


def test_readme_is_a_short_user_guide():
    size = len(README.read_bytes())
    assert size <= README_MAX_BYTES, f'README.md is {size} bytes; move detail into docs/'
    text = README.read_text()
    for command in ('./lab main', './lab test'):
        assert command in text


def _pages() -> list[Path]:
    return [README, *sorted(DOCS.glob('*.md'))]


def _strip_code(text: str) -> str:
    text = re.sub(r'^```.*?^```', '', text, flags=re.S | re.M)
    return re.sub(r'`[^`\n]*`', '', text)


LINK = re.compile(r'\[[^\]\n]*\]\(([^)\s]+)\)')
"""A Markdown link or image: [text](target)."""


def _links(path: Path) -> list[str]:
    return LINK.findall(_strip_code(path.read_text()))


def _anchors(path: Path) -> set[str]:
    """GitHub's anchors of a Markdown file's headings."""
    out = set()
    text = re.sub(r'^```.*?^```', '', path.read_text(), flags=re.S | re.M)
    for line in text.splitlines():
        m = re.match(r'#{1,6}\s+(.*)', line)
        if m:
            slug = re.sub(r'[^\w\- ]', '', m.group(1).strip().lower()).replace(' ', '-')
            out.add(slug)
    return out


def test_link_checker_sees_links_and_anchors():
    assert 'measurements.md#fault-injection' in _links(DOCS / 'safety.md')
    assert 'fault-injection-piezo-lab-faults' in _anchors(DOCS / 'safety.md')
    assert LINK.findall('[a](b.md) ![img](c.png) `[x](y.md)`') == ['b.md', 'c.png', 'y.md']
    assert _strip_code('see `[x](y.md)` and\n```\n[z](w.md)\n```\n') == 'see  and\n\n'


@pytest.mark.parametrize('page', _pages(), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_relative_links_resolve(page):
    for target in _links(page):
        if re.match(r'[a-z][a-z0-9+.-]*:', target):  # https:, mailto:
            continue
        file, _, anchor = target.partition('#')
        dest = (page.parent / file).resolve() if file else page
        assert dest.exists(), f'{page.name}: broken link {target}'
        assert dest.is_relative_to(ROOT), f'{page.name}: link leaves the repository: {target}'
        if anchor and dest.suffix == '.md':
            assert anchor in _anchors(dest), f'{page.name}: no heading for {target}'


def test_every_docs_page_is_linked_from_the_readme():
    linked = {(README.parent / t.partition('#')[0]).resolve() for t in _links(README)}
    pages = sorted(DOCS.glob('*.md'))
    assert pages
    for page in pages:
        assert page.resolve() in linked, f'{page.name} is not linked from README.md'


def _layout_paths() -> list[str]:
    text = README.read_text()
    section = text.split('\n## Layout\n', 1)[1].split('\n## ', 1)[0]
    rows = [line for line in section.splitlines() if line.startswith('| `')]
    return [re.match(r'\| `([^`]+)`', row).group(1).rstrip('/') for row in rows]


def test_readme_layout_table_matches_the_tree():
    paths = _layout_paths()
    assert paths, 'no layout table under "## Layout" in README.md'
    for path in paths:
        assert (ROOT / path).exists(), f'README layout lists {path}, which does not exist'
    listed = {p for p in paths if p.startswith('src/') and p.count('/') == 1}
    packages = {f'src/{d.name}' for d in (ROOT / 'src').iterdir()
                if d.is_dir() and not d.name.startswith(('.', '_')) and
                not d.name.endswith('.egg-info')}
    assert packages, 'no package under src/'
    assert listed == packages, f'README layout: missing {packages - listed}, ' \
                               f'not in src/ {listed - packages}'
