"""`hirlbench teach`: a browser teaching interface that records people's teaching in schema v1.

A participant's browser is the teacher of an ordinary :func:`hirlbench.sim.session.run_session`:
:class:`~hirlbench.teach.live.BrowserTeacher` answers ``decide(step_context)`` with what the
person clicked within the study's pace (good/bad feedback on the robot's move, or moves of a
take-over demonstration). Rows go to disk as the session runs (:mod:`hirlbench.teach.record`);
:mod:`hirlbench.teach.app` is the web layer (Starlette, served by uvicorn) and
:mod:`hirlbench.teach.study` ties participants, tasks and recording together.
"""
