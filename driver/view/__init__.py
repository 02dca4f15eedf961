"""manylights.view: the browser viewer (`manylights view SCENE`).

A local web server (server.py) shows a session (session.py): the image rendering in passes
(progressive.py, over the selective scheduler and the one pass loop) with the estimator,
camera (camera.py) and painted regions (regions.py) the page chooses, and writes the plan,
image and view it has (export.py). The page is static/index.html; the messages between
them are protocol.py's."""
