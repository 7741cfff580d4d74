"""The application layer: what runs atmos and :mod:`fitting` for a user, above both libraries.

``_cli`` (the ``atmos`` command, with ``_render_command``, ``_fit_cli``, ``_fit_demo`` and
``_limits``), ``_batch`` (``atmos fit-batch`` and ``atmos render-batch``: manifests, results
tables, worker pools) and the viewer's server (``_viewer``, atmos's pages, on ``_http``, a
bounded loopback HTTP server). Modules here may import anything in ``atmos`` and ``fitting``;
nothing in either imports them (``tests/test_layering.py``).
"""
