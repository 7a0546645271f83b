"""Comparison of metrics documents (``MetricsTable.to_dict`` per table, what ``report --json``
and ``simulate --json`` write), shared by the tests that check a command's JSON output."""

from typing import Dict


def compare_tables(got: dict, want: dict, rename: Dict[str, str] = None,
                   atol: float = 1e-9) -> None:
    """Assert two JSON metrics documents hold the same tables, columns and values."""
    rename = rename or {}
    assert sorted(rename.get(k, k) for k in got) == sorted(want)
    for key, table in got.items():
        other = want[rename.get(key, key)]
        assert table['joints'] == other['joints'], key
        assert list(table['columns']) == list(other['columns']), key
        for name, column in table['columns'].items():
            expected = other['columns'][name]
            assert column['unit'] == expected['unit'], (key, name)
            assert len(column['values']) == len(expected['values']) > 0, (key, name)
            for a, b in zip(column['values'], expected['values']):
                if a is None or b is None:
                    assert a is b, (key, name, a, b)
                else:
                    assert abs(a - b) <= atol, (key, name, a, b)
