"""Griffe extension: Sphinx cross-reference roles in docstrings as inline code, for the API pages.

The docstrings are numpydoc, read by Sphinx-style tools and by people in a
terminal; ``:func:`~shoal.sim.simulate``` would show up literally in the
MkDocs site.  This turns ``:role:`~a.b.c``` into ```c``` and ``:role:`a.b.c```
into ```a.b.c``` (the roles func, class, meth, mod, attr, data, exc, obj).
"""

import re

import griffe

ROLE = re.compile(r":(?:py:)?(?:func|class|meth|mod|attr|data|exc|obj):`(~?)([^`]+)`")


def plain(text: str) -> str:
    """``text`` with every Sphinx role replaced by inline code (``~`` keeps the last name only)."""
    return ROLE.sub(lambda m: "`" + (m.group(2).rsplit(".", 1)[-1] if m.group(1) else m.group(2)) + "`", text)


class SphinxRoles(griffe.Extension):
    """Rewrite each object's docstring when griffe loads it."""

    def on_instance(self, *, obj, **kwargs):
        if obj.docstring is not None:
            obj.docstring.value = plain(obj.docstring.value)
