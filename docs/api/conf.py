"""Sphinx configuration of the istlung API reference.

Build (warnings are errors) and run the examples in the docstrings::

    python -m sphinx -W -b html docs/api docs/api/_build/html
    python -m sphinx -W -b doctest docs/api docs/api/_build/doctest
"""

project = "istlung"
extensions = ["sphinx.ext.autodoc", "sphinx.ext.doctest", "numpydoc"]
exclude_patterns = ["_build"]
autodoc_default_options = {"members": False}
autodoc_typehints = "none"
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
# the examples in the docstrings are doctests
doctest_test_doctest_blocks = "default"
doctest_global_setup = "import istlung"
html_theme = "alabaster"
