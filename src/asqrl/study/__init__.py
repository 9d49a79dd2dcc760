"""The user study as software: the protocol (a file and a state machine) first; the web layer sits on top.

Only :mod:`asqrl.study.protocol` exists so far: `asq study init` writes the paper's
protocol, and the state machine says which step of a session comes next and what
an answer must contain.
"""

from .protocol import Protocol, Step, check_answer, default_protocol, load_protocol, session_steps

__all__ = ["Protocol", "Step", "check_answer", "default_protocol", "load_protocol", "session_steps"]
