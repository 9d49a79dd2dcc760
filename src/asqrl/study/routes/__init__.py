"""The study server's routes, one router per role, which :func:`asqrl.study.server.create_app` includes.

* :mod:`.public`: the pages and static files, and ``/api/ready`` (no token, no data);
* :mod:`.participant`: the participant's session and their takes on the 3D arm (``X-Token``);
* :mod:`.arm`: the 3D view itself, viser's client page and its websocket relay (a view key);
* :mod:`.experimenter`: participants, recordings, rollout files, the export (``X-Admin-Token``);
* :mod:`asqrl.study.recruitment`: joining by an entry link, and its admin endpoints.

Each route reads the app it serves from ``request.app.state`` (set by ``create_app``:
``study``, ``admin_token``, ``arm_view``, ``bag_folder``, ``watcher``, ``preparation``, ``shown``);
who may ask is checked by the dependencies of :mod:`.guards`, and what each endpoint
returns is a model of :mod:`.models`, so ``/openapi.json`` documents it.
"""
