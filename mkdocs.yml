# The documentation site: `make docs` (= mkdocs build --strict) writes it to site/.
# Pictures and generated tables come from docs/figures.py (see docs/gallery.md).
site_name: dvr — differentiable direct volume rendering
site_description: >-
  An emission–absorption direct volume renderer in Dr.Jit with a JAX reference,
  Mitsuba 3 cross-checks and transfer-function fitting.
docs_dir: docs
site_dir: site
strict: true
# page.html, not page/: the built site opens from disk (file://) as well as from a server
use_directory_urls: false

# the version from pyproject.toml (footer, extra.version) and figures linked to themselves
hooks:
  - docs/hooks/site.py

theme:
  name: material
  # no Google Fonts: the site must work offline (the browser test fails on any failed request)
  font: false
  features:
    - navigation.sections
    - navigation.top
    - navigation.indexes
    - content.code.copy
    - toc.follow
  palette:
    - scheme: default
      primary: blue grey
      accent: deep orange

nav:
  - Home: index.md
  - Install: install.md
  - Background:
      - Concepts: concepts.md
      - The model and its quadrature: theory.md
      - Rendering modes: modes.md
      - What EA leaves out (scattering): scattering.md
  - Tutorials:
      - Render a scene: tutorial_render.md
      - Fit a transfer function: tutorial_fit.md
      - Check the gradients: tutorial_gradcheck.md
      - Cross-check with Mitsuba 3: tutorial_crosscheck.md
      - Fit ParaView screenshots: vtk_tutorial.md
  - Reference:
      - Scene files: scenes.md
      - "dvr and VTK: the mapping": vtk.md
      - Fitting: fitting.md
      - Scaling out (Ray, series, sweeps): scaling.md
      - Inverse rendering from Python: inverse_rendering.md
      - Python API: api.md
      - Troubleshooting: troubleshooting.md
      - FAQ: faq.md
  - Results:
      - Gallery: gallery.md
      - Benchmarks: benchmarks.md
  - Credits: credits.md

# The script and the generated includes live in docs/ but are not pages.
exclude_docs: |
  figures/
  hooks/
  generated/
  __pycache__/

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - admonition
  - attr_list
  - def_list
  - footnotes
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  # $...$ and $$...$$ equations, typeset in the browser by the vendored KaTeX below
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: [docs, .]
      check_paths: true

# KaTeX served from the site itself (docs/assets/katex/VENDORED.txt says which version and
# where from): no CDN, so the typeset equations work offline
extra_css:
  - assets/katex/katex.min.css
  - assets/stylesheets/dvr.css
extra_javascript:
  - assets/katex/katex.min.js
  - assets/katex/contrib/auto-render.min.js
  - assets/javascripts/katex.js

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            docstring_options:
              # The docstrings give types in the signatures, not in the text, and
              # document related parameters together ("origins, directions: ...").
              warn_missing_types: false
              warn_unknown_params: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 3
            members_order: source
            show_submodules: false
            show_signature_annotations: true
            filters: ["!^_"]
