"""The numbers a reading quotes against the numbers the report drew.

A reading (the prose of docs/results.md, docs/claims.md and the README's headline section,
outside the generated blocks and the code) may quote a number only if the report drew it:
a cell of a generated block, or a value of a fresh result's row (a seed's success, its
collisions, its success per control variant). The numbers checked are the decimals with two
or more places, which is how every success, collision rate, difference and probability is
written; each must equal a drawn number at the places it shows (0.91 quotes a drawn 0.911,
not 0.904). Signs are ignored: "+0.014" and "-0.014" quote 0.014. Integers and numbers with
one decimal place (a scale, a seed count, a budget, a setting such as k = 0.6) are not
checked.

>>> drawn = drawn_numbers({"x": "| 0.911 | 0.0161 |"}, [])
>>> undrawn_numbers("EMFAC ends at 0.91 with 0.016 collisions, ITD3 at 0.87.", drawn)
['0.87']
"""
from __future__ import annotations

import re

DECIMAL = re.compile(r"(?<![\w.])[+\-−]?(\d+\.\d{2,})(?!\w|\.\d)")
BLOCK = re.compile(r"<!-- report:([\w-]+) -->\n.*?<!-- /report:\1 -->", re.DOTALL)
CODE = re.compile(r"```.*?```|`[^`\n]*`", re.DOTALL)
# the row values a reading may quote (the per-seed numbers behind a table's means)
ROW_KEYS = ("success_rate", "collision_rate", "test_reward", "missile_agile",
            "missile_sluggish", "acceleration", "velocity")


def drawn_numbers(blocks: dict[str, str], rows: list[dict]) -> set[str]:
    """Every number of the generated ``blocks`` and of the ``rows``' values, as written
    (a row's float at 3 and 4 places)."""
    text = "\n".join(blocks.values())
    out = {m.group(1) for m in DECIMAL.finditer(text)}
    for r in rows:
        for key in ROW_KEYS:
            if isinstance(r.get(key), float):
                out |= {f"{abs(r[key]):.3f}", f"{abs(r[key]):.4f}"}
    return out


def _is_drawn(number: str, drawn: set[str]) -> bool:
    if number in drawn:
        return True
    places = len(number.split(".")[1])
    return any(len(d.split(".")[1]) > places and f"{float(d):.{places}f}" == number
               for d in drawn)


def reading_text(markdown: str) -> str:
    """``markdown`` without its generated blocks, its code and its table rows."""
    text = CODE.sub("", BLOCK.sub("", markdown))
    return "\n".join(line for line in text.splitlines() if not line.lstrip().startswith("|"))


def undrawn_numbers(reading: str, drawn: set[str]) -> list[str]:
    """The numbers of ``reading`` (already without blocks and code) that ``drawn`` lacks."""
    return [m.group(1) for m in DECIMAL.finditer(reading) if not _is_drawn(m.group(1), drawn)]


__all__ = ["drawn_numbers", "reading_text", "undrawn_numbers"]
