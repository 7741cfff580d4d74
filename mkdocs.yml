# The documentation site: the README's sections, the topic pages in docs/, and an API
# reference generated from the docstrings. Build with `mkdocs build --strict`, preview with
# `mkdocs serve` (docs/site.md). The pages from README.md and the API pages are written at
# build time by docs/hooks/pages.py: README.md stays the single source, and each package's
# __all__ decides which names its API page shows.
site_name: atmos
site_description: A differentiable renderer of planetary atmospheres, built to fit atmosphere parameters to images.
docs_dir: docs
exclude_docs: |
  hooks/
  make_images.py

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy

hooks:
  - docs/hooks/pages.py

# The navigation is set by the hook (README order, then docs/*.md, then the API pages).
watch:
  - README.md
  - atmos
  - fitting

markdown_extensions:
  - admonition
  - attr_list
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            extensions:
              - docs/hooks/comment_docstrings.py:CommentDocstrings
            show_signature: true
            show_signature_annotations: true
            separate_signature: true
            signature_crossrefs: false
            show_root_heading: true
            show_root_full_path: true
            show_source: false
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: true
            heading_level: 3
