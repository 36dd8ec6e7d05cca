"""Sphinx configuration of the ems-subway documentation site.

Built by ``make docs`` (``docs/site/build_site.py``), which stages the sources under
``build/docs-src/`` (this folder's pages, ``docs/*.md`` and the quick profile's
executed notebooks) and runs Sphinx on them with warnings as errors. The notebooks
are rendered with the outputs they were executed with: never re-executed here.
"""

import re

import sphinx.ext.autosummary as autosummary_module

import ems_core

project = "ems-subway"
author = "the ems-subway developers"
copyright = "the ems-subway developers (MIT License)"
release = version = ems_core.__version__

extensions = [
    "myst_nb",  # Markdown (MyST) pages and .ipynb notebooks; brings myst_parser
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.napoleon",  # NumPy/Google "Parameters" sections, where a docstring has them
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
]

root_doc = "index"
exclude_patterns = ["_build", "**.ipynb_checkpoints"]

# -- notebooks: render the executed copies as they are ---------------------------------
nb_execution_mode = "off"
nb_merge_streams = True  # one block per cell for stdout/stderr progress lines
# text/markdown outputs (Table I, the claims, the studies' tables) through the MyST parser, which
# knows pipe tables: myst-nb's default, CommonMark, does not, and showed them as raw `| a | b |` text
nb_render_markdown_format = "myst"
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist"]
myst_heading_anchors = 3

# -- API pages from the docstrings ----------------------------------------------------
autosummary_generate = True
# The API index shows each module's first sentence. Sphinx's autosummary ends it at the first
# period followed by a space, which cut "The log-AR(1) fit (paper eq. 3) ..." after "eq.": a
# sentence ends here at a period followed by a space and a capital (or at the paragraph's end),
# and a few more abbreviations never end one.
autosummary_module.periods_re = re.compile(r"\.\s+(?=[A-Z\u00c0-\u00dd])")
autosummary_module.WELL_KNOWN_ABBREVIATIONS = (*autosummary_module.WELL_KNOWN_ABBREVIATIONS,
                                               "cf.", "eq.", "Eq.", "eqs.", "Fig.", "Figs.", "Sec.", "No.", "resp.")
# Each object is documented once, in the module that defines it: a package's __all__
# re-exports (ems_core.sdp, ems_core.mpc) would document it twice, and make its name ambiguous.
autodoc_default_options = {"members": True, "show-inheritance": True, "ignore-module-all": True}
autodoc_member_order = "bysource"
autodoc_typehints = "description"
# Docstrings are reStructuredText with NumPy-style sections in places; napoleon reads the
# sections and leaves the rest alone.
napoleon_numpy_docstring = True
napoleon_google_docstring = False


# The docstrings are reStructuredText for their roles and literals, but their running text
# writes absolute values as |x| and names like "law__" or "u_", and they use no substitutions
# or bare-word hyperlinks. docutils would read |x| as a substitution and "law__" as a link
# reference (undefined: an error). Escape both in running text only: not inside inline
# literals or roles, literal blocks (after "::"), doctests or tables.
_ABS_VALUE = re.compile(r"(?<![\\|])\|(?=\S)([^|\n]*?\S)\|(?![|_])")
_TRAILING_UNDERSCORES = re.compile(r"(?<=\w)(_{1,2})(?=[\s\"').,;:!?\]]|$)")
_INLINE_LITERAL = re.compile(r"(``.+?``|`[^`]+`_{0,2})")


def _escape_text(text):
    text = _ABS_VALUE.sub(r"\\|\1\\|", text)
    return _TRAILING_UNDERSCORES.sub(lambda m: "\\_" * len(m.group(1)), text)


def _escape_running_text(app, what, name, obj, options, lines):
    literal_indent = None  # indentation of the paragraph that opened a literal block
    for i, line in enumerate(lines):
        stripped = line.lstrip()
        indent = len(line) - len(stripped)
        if literal_indent is not None:
            if not stripped or indent > literal_indent:
                continue
            literal_indent = None
        if stripped.startswith((">>>", "|", "+")):
            continue
        parts = _INLINE_LITERAL.split(line)
        lines[i] = "".join(p if k % 2 else _escape_text(p) for k, p in enumerate(parts))
        if stripped.endswith("::"):
            literal_indent = indent


def setup(app):
    app.connect("autodoc-process-docstring", _escape_running_text)


# -- HTML -----------------------------------------------------------------------------
html_theme = "alabaster"
html_title = f"ems-subway {release}"
html_theme_options = {
    "description": "Braking energy storage and ventilation in a subway station: "
    "the reproducible companion of Rigaut et al.",
    "fixed_sidebar": True,
    "page_width": "1100px",
    "sidebar_width": "260px",
}
html_sidebars = {"**": ["about.html", "navigation.html", "searchbox.html"]}
# _static/custom.css (alabaster links it on every page): wide tables and diagrams scroll sideways
html_static_path = ["_static"]
