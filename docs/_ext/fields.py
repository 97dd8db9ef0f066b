"""Sphinx extension: the scenario field reference, generated from the validator's schema.

``{scenario-fields} KEY`` renders the table KEY of
:func:`rendezvous.scenario.reference.field_tables` (``top``, ``constants``,
``perturbations.motor``, ...): field, type, default, unit, valid range, meaning. Every
table of the schema must be rendered somewhere: a table left out (a new one, say) is a
warning, so ``make docs`` (warnings are errors) fails; a field without a description
fails :func:`field_tables` itself.
"""

from __future__ import annotations

from docutils import nodes
from sphinx.application import Sphinx
from sphinx.util import logging
from sphinx.util.docutils import SphinxDirective

from rendezvous.scenario.reference import field_tables

logger = logging.getLogger(__name__)

COLUMNS = ("field", "type", "default", "unit", "valid range", "meaning")
WIDTHS = (22, 9, 9, 7, 18, 35)


def _cell(text: str, literal: bool = False) -> nodes.entry:
    entry = nodes.entry()
    para = nodes.paragraph()
    para += nodes.literal(text, text) if literal else nodes.Text(text)
    entry += para
    return entry


def _table(rows) -> nodes.table:
    table = nodes.table(classes=["scenario-fields"])
    group = nodes.tgroup(cols=len(COLUMNS))
    table += group
    for w in WIDTHS:
        group += nodes.colspec(colwidth=w)
    head = nodes.thead()
    row = nodes.row()
    for c in COLUMNS:
        row += _cell(c)
    head += row
    group += head
    body = nodes.tbody()
    for r in rows:
        row = nodes.row(ids=[nodes.make_id("field-" + r.path)])
        row += _cell(r.path, literal=True)
        row += _cell(r.kind)
        row += _cell(r.default, literal=r.default not in ("required", "–"))
        row += _cell(r.unit)
        row += _cell(r.range)
        row += _cell(r.doc)
        body += row
    group += body
    return table


class ScenarioFields(SphinxDirective):
    """``{scenario-fields} KEY``: the fields of one table of a scenario file."""

    required_arguments = 1

    def run(self):
        key = self.arguments[0]
        tables = {t.key: t for t in field_tables()}
        if key not in tables:
            raise self.error(f"no scenario table {key!r}; tables: {', '.join(tables)}")
        self.env.rendezvous_field_tables = getattr(self.env, "rendezvous_field_tables", set())
        self.env.rendezvous_field_tables.add(key)
        t = tables[key]
        intro = nodes.paragraph(text=t.intro)
        return [intro, _table(t.rows)]


def _merge(app, env, docnames, other):
    env.rendezvous_field_tables = (getattr(env, "rendezvous_field_tables", set())
                                   | getattr(other, "rendezvous_field_tables", set()))


def _purge(app, env, docname):
    pass  # the set only grows within one build; a fresh build starts empty


def _check(app: Sphinx, env):
    done = getattr(env, "rendezvous_field_tables", set())
    missing = [t.key for t in field_tables() if t.key not in done]
    if missing:
        logger.warning("scenario tables without a {scenario-fields} directive in the docs: "
                       + ", ".join(missing))


def setup(app: Sphinx):
    app.add_directive("scenario-fields", ScenarioFields)
    app.connect("env-merge-info", _merge)
    app.connect("env-purge-doc", _purge)
    app.connect("env-check-consistency", _check)
    return {"version": "1", "parallel_read_safe": True, "parallel_write_safe": True}
