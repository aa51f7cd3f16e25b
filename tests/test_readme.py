"""The README stays short, and every relative link in the documentation resolves."""

from pathlib import Path
import re

import pytest

ROOT = Path(__file__).resolve().parents[1]
README_MAX_BYTES = 12 * 1024
# Documents other engineers are writing; links to them may land before the files do.
PENDING_DOCS = {'docs/real_cell_bringup.md', 'docs/perception_robustness.md',
                'docs/graph_results.md', 'docs/input_validation.md'}

_FENCE = re.compile(r'^```.*?^```', re.MULTILINE | re.DOTALL)
_LINK = re.compile(r'\[[^\]]*\]\(([^)\s]+)\)')


def documents():
    return ([ROOT / 'README.md'] + sorted((ROOT / 'docs').glob('*.md'))
            + sorted(ROOT.glob('tvf_*/README.md')))


def relative_links(path: Path):
    text = _FENCE.sub('', path.read_text(encoding='utf-8'))
    for target in _LINK.findall(text):
        if re.match(r'[a-z][a-z0-9+.-]*:', target) or target.startswith('#'):
            continue  # a URL or an anchor in the same file
        yield target


def heading_anchors(path: Path):
    """GitHub's anchors of the Markdown headings of `path`."""
    text = _FENCE.sub('', path.read_text(encoding='utf-8'))
    anchors = set()
    for heading in re.findall(r'^#+\s+(.*?)\s*$', text, re.MULTILINE):
        anchors.add(re.sub(r'[^\w\- ]', '', heading.lower()).replace(' ', '-'))
    return anchors


def test_readme_is_at_most_12_kb():
    size = len((ROOT / 'README.md').read_text(encoding='utf-8').encode())
    assert size <= README_MAX_BYTES, f'README.md is {size} bytes, over {README_MAX_BYTES}'


def test_documents_exist():
    names = {str(p.relative_to(ROOT)) for p in documents()}
    assert {'README.md', 'docs/README.md', 'docs/interfaces.md', 'docs/results.md'} <= names


@pytest.mark.parametrize('document', documents(), ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(document):
    broken = []
    for target in relative_links(document):
        file_part, _, anchor = target.partition('#')
        resolved = (document.parent / file_part).resolve()
        try:
            name = str(resolved.relative_to(ROOT))
        except ValueError:
            broken.append(f'{target} (outside the repository)')
            continue
        if name in PENDING_DOCS and not resolved.exists():
            continue
        if not resolved.exists():
            broken.append(f'{target} (no such file)')
        elif anchor and resolved.suffix == '.md' and anchor not in heading_anchors(resolved):
            broken.append(f'{target} (no heading #{anchor} in {name})')
    assert not broken, f'{document.relative_to(ROOT)}: broken links: {broken}'


def test_link_check_finds_a_broken_link(tmp_path):
    page = tmp_path / 'page.md'
    page.write_text('[ok](page.md) [gone](missing.md) [web](https://example.org) [a](#x)\n'
                    '```\n[in code](nothing.md)\n```\n', encoding='utf-8')
    assert list(relative_links(page)) == ['page.md', 'missing.md']


def test_heading_anchors_follow_github(tmp_path):
    page = tmp_path / 'page.md'
    page.write_text('# The ROS graph against `tvf-evaluate`\n## sim_bridge (simulation only)\n'
                    '```\n# a comment, not a heading\n```\n', encoding='utf-8')
    assert heading_anchors(page) == {'the-ros-graph-against-tvf-evaluate',
                                     'sim_bridge-simulation-only'}
