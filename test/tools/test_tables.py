"""The documented tables are what the commands print: ``contact_table`` against
docs/collision_reaction.md's two tables (3-axis and 6-axis, with its figure's plotted curves),
``compare`` against docs/RESULTS.md's observer table.

Each documented number is read from the doc itself and must be the command's value at the
doc's printed precision (the last digit the doc shows, rounded): a changed result, or a doc
left behind by a change, fails here. The wall-clock column (``compare``'s update cost) is a
benchmark figure and is not compared.
"""

import re
from typing import Dict, List

import numpy as np
import pytest

from almega_fto_ros.cli import compare, contact_table

from plotted import capture
from rostest import ROOT

DOCS = ROOT / 'docs'


def markdown_tables(text: str) -> List[List[List[str]]]:
    """Return every Markdown table of ``text``: its rows (header first, the ``---`` line
    dropped), each a list of cell texts."""
    tables, rows = [], []
    for line in text.splitlines() + ['']:
        if line.startswith('|'):
            cells = [c.strip() for c in line.strip().strip('|').split('|')]
            if not all(set(c) <= set('-: ') for c in cells):
                rows.append(cells)
        elif rows:
            tables.append(rows)
            rows = []
    return tables


def table_with(text: str, first_header: str, second_header: str) -> List[List[List[str]]]:
    """Return the tables of ``text`` whose first two column titles start as given."""
    return [t for t in markdown_tables(text)
            if t[0][0].startswith(first_header) and t[0][1].startswith(second_header)]


def resolution(text: str) -> float:
    """Return the unit of the last printed digit of a number (``59.0``: 0.1; ``1.36e+03``:
    10; ``1363``: 1)."""
    mantissa, _, exponent = text.lower().partition('e')
    decimals = len(mantissa.partition('.')[2])
    return 10.0 ** (int(exponent or 0) - decimals)


def agrees(doc: str, value: str) -> bool:
    """Return whether the command's cell ``value`` is the doc's cell ``doc`` at the printed
    precision (the coarser of the two: the doc's last digit, or the command's ``%.3g``):
    equal texts ('-'), or numbers within half that digit (``3.073 (held)`` compares 3.073,
    ``426 %`` 426; the command's 'nan' is the doc's '-')."""
    doc = doc.replace('(held)', '').replace('%', '').strip()
    value = value.replace('(held)', '').replace('%', '').strip()
    if doc == '-':
        return value in ('-', 'nan')
    if re.fullmatch(r'-?\d+(\.\d+)?', doc) is None:
        return doc == value
    unit = max(resolution(doc), resolution(value))
    return abs(float(value) - float(doc)) <= 0.5 * unit * (1 + 1e-9) + 1e-12


def rows_by_key(table: List[List[str]], key_columns: int) -> Dict[tuple, List[str]]:
    """Return ``{first key_columns cells: the row}`` of a table's body."""
    return {tuple(row[:key_columns]): row for row in table[1:]}


@pytest.mark.parametrize('scenario, which', [('contact', 0), ('contact_almega16', 1)])
def test_contact_table_prints_the_documented_table(scenario, which, capsys, monkeypatch,
                                                   tmp_path):
    """``contact_table --scenario S --plot F``: every row of collision_reaction.md's table for
    S (4 strategies x 2 speeds, every column) at the doc's precision; the figure has one axes
    per strategy, each the strategy's |F| (its peak the table's) and the two limits."""
    documented = table_with((DOCS / 'collision_reaction.md').read_text(), 'strategy', 'ω')
    assert len(documented) == 2, 'the 3-axis and the 6-axis table'
    doc = rows_by_key(documented[which], 2)
    figures = capture(monkeypatch)
    assert contact_table.main(['--scenario', scenario, '--plot',
                               str(tmp_path / 'contact.png')]) == 0
    printed = table_with(capsys.readouterr().out, 'strategy', 'omega')
    assert len(printed) == 1
    got = rows_by_key(printed[0], 2)
    assert set(got) == set(doc) and len(doc) == 8, (sorted(got), sorted(doc))
    for key, row in doc.items():
        assert len(row) == len(got[key]) == 9, (key, row, got[key])
        wrong = [(title, d, v) for title, d, v in zip(documented[which][0], row, got[key])
                 if not agrees(d, v)]
        assert not wrong, (scenario, key, wrong)
    (axes_list,) = figures.values()
    assert [lines[0][0] for lines in axes_list] == ['none', 'stop', 'float', 'reflex']
    for lines in axes_list:
        assert len(lines) == 3, [label for label, _, _ in lines]  # |F|, transient, quasi-static
        label, _, force = lines[0]
        assert agrees(doc[(label, '1')][2], f'{force.max():.0f}'), (label, force.max())
        assert [float(np.unique(y)[0]) for _, _, y in lines[1:]] == [320.0, 160.0]


def test_compare_prints_the_documented_table(capsys):
    """``compare`` (its default 20 s noisy run): every row of RESULTS.md's observer table, every
    column but the wall-clock cost, at the doc's precision."""
    documented = table_with((DOCS / 'RESULTS.md').read_text(), 'observer', 'alpha')
    assert len(documented) == 1
    doc = rows_by_key(documented[0], 2)
    assert compare.main([]) == 0
    printed = table_with(capsys.readouterr().out, 'observer', 'alpha')
    assert len(printed) == 1
    got = rows_by_key(printed[0], 2)
    assert set(got) == set(doc) and len(doc) == 7, (sorted(got), sorted(doc))
    titles = documented[0][0]
    assert titles[-1].startswith('update cost')
    for key, row in doc.items():
        wrong = [(title, d, v) for title, d, v in zip(titles[:-1], row[:-1], got[key][:-1])
                 if not agrees(d, v)]
        assert not wrong, (key, wrong)


def test_agrees_reads_the_docs_precision():
    """The comparison rule on its own: the doc's last digit decides the tolerance."""
    assert agrees('0.01', '0.0102') and not agrees('0.01', '0.0151')
    assert agrees('59.0', '59.0') and not agrees('59.0', '59.1')
    assert agrees('1363', '1363') and not agrees('1363', '1365')
    assert agrees('3.073 (held)', '3.073') and agrees('426 %', '426')
    assert agrees('-', 'nan') and agrees('-', '-') and not agrees('-', '12.0')
    assert agrees('1357', '1.36e+03') and not agrees('1357', '1.37e+03')
