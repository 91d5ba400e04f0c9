"""The README's reference tables are the code's: regenerate them with
``python -m piezo_controllers.docs --write README.md`` when a parameter or topic changes."""
from pathlib import Path

from piezo_controllers.docs import node_specs, with_tables
from piezo_msgs_py.topics import ALL_TOPICS, markdown_table

README = Path(__file__).resolve().parents[1] / 'README.md'


def test_readme_parameter_tables_are_current():
    text = README.read_text()
    assert with_tables(text) == text
    for specs in node_specs().values():
        for spec in specs:
            assert f'`{spec.name}`' in text


def test_readme_topic_table_is_current():
    text = README.read_text()
    assert markdown_table() in text
    for topic in ALL_TOPICS:
        assert f'`{topic.name}`' in text
