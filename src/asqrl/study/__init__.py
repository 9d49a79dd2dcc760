"""The user study as software, in layers: :mod:`~asqrl.study.protocol` (the study file and the session as a
state machine, no HTTP, no SQL), :mod:`~asqrl.study.store` (SQLite), :mod:`~asqrl.study.session` (the protocol
over the store), :mod:`~asqrl.study.server` (a thin FastAPI app), :mod:`~asqrl.study.simulate` (participants
over HTTP) and :mod:`~asqrl.study.export` (tidy CSVs). The browser pages are not built yet.
"""

from .protocol import Protocol, Step, check_answer, default_protocol, load_protocol, session_steps

__all__ = ["Protocol", "Step", "check_answer", "default_protocol", "load_protocol", "session_steps"]
