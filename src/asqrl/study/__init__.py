"""The user study as software, in layers: :mod:`~asqrl.study.protocol` (the study file and the session as a
state machine, no HTTP, no SQL), :mod:`~asqrl.study.store` (SQLite), :mod:`~asqrl.study.session` (the protocol
over the store), :mod:`~asqrl.study.server` (a thin FastAPI app and its pages in ``web/``),
:mod:`~asqrl.study.arm` (the arm in the browser), :mod:`~asqrl.study.watch` (a real arm's bags from a
folder), :mod:`~asqrl.study.simulate` (participants over HTTP), :mod:`~asqrl.study.export` (tidy CSVs),
:mod:`~asqrl.study.analysis` with :mod:`~asqrl.study.report` (the paper's analysis) and
:mod:`~asqrl.study.power` (how many participants).
"""

from .protocol import Protocol, Step, check_answer, default_protocol, load_protocol, session_steps

__all__ = ["Protocol", "Step", "check_answer", "default_protocol", "load_protocol", "session_steps"]
