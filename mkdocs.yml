# Documentation site: `mkdocs build --strict` (run by tests/test_docs.py) or `mkdocs serve`.
# MkDocs + mkdocstrings rather than Sphinx: the guides in docs/ are plain Markdown, which MkDocs
# reads as they are (Sphinx would need them in reST or through MyST), and mkdocstrings builds the
# API reference from the docstrings with griffe, statically, without importing torch or cvxpy.
# The plain `mkdocs` theme: no theme package to install.
site_name: rccm-verify
site_description: Synthesize and certify neural robust control contraction metrics on Lie groups
docs_dir: docs
site_dir: site
theme:
  name: mkdocs
  navigation_depth: 3

# The README is the home page (one source); the hook rewrites its `docs/...` links for the site.
hooks:
  - docs/hooks/readme.py
exclude_docs: |
  /hooks/

nav:
  - Home: index.md
  - Certificate: certificate.md
  - Design: design.md
  - Adding a system: adding-a-system.md
  - Findings: findings.md
  - API reference:
      - rccm_verify: api/rccm_verify.md
      - synthesis: api/synthesis.md
      - certify: api/certify.md
      - studies: api/studies.md

# Every broken reference is a warning, so that --strict fails on it: a missing page or file, an
# absolute link, a link mkdocs cannot resolve, a missing anchor, a page left out of the nav.
validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    absolute_links: warn
    unrecognized_links: warn
    anchors: warn

watch:
  - README.md
  - rccm_verify
  - synthesis
  - certify
  - studies

markdown_extensions:
  - toc:
      permalink: true

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            # the names in each module's `__all__` (griffe's "public"), which hides `_` names
            filters: public
            show_if_no_docstring: false
            show_root_heading: true
            show_root_full_path: true
            show_source: false
            members_order: source
            merge_init_into_class: true
            show_signature_annotations: true
            docstring_style: google
            heading_level: 2
