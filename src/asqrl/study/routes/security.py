"""What every response says about itself: never cached, a Content-Security-Policy, no sniffing, no referrer.

Tokens travel in JSON (``/api/join``, ``/api/admin/participants``, a re-issued link), so
no response may be kept by a browser's or a proxy's cache: each gets ``Cache-Control:
no-store`` unless it says otherwise (none does). Each also gets
``X-Content-Type-Options: nosniff``, ``Referrer-Policy: no-referrer`` (a URL under
``/arm/`` carries a participant's view key) and a policy:

* :data:`PAGE_POLICY` for the study's own pages (``/``, ``/join``, ``/admin``) and
  everything else: scripts and stylesheets from the server only, no inline code or
  ``style=`` attribute, requests to the server only, frames of the server's own 3D
  view only, and never inside anyone's frame (``frame-ancestors 'none'``: no
  clickjacking of the consent or the experimenter's buttons);
* :func:`arm_policy` for viser's client page (``/arm/{key}/``, an iframe of the
  participant's page: ``frame-ancestors 'self'``). Its code is inline: a loader
  script that unpacks the bundle with WebAssembly and inserts it as an inline
  module, and our camera script (:data:`asqrl.study.arm.relay.PARTICIPANT_SCRIPT`).
  Each is allowed by its sha256 (viser 1.1.1's pinned in :data:`VISER_SCRIPTS`; a
  test fails if the page as served has any other inline script). The page also needs
  ``'unsafe-eval'`` (which includes ``'wasm-unsafe-eval'``): the loader compiles
  WebAssembly, and the bundle's Gaussian-splat sorter, an emscripten module set up
  when the page loads, builds its bindings with ``Function()`` (without it every load
  ends in an uncaught ``EvalError``); ``worker-src blob:`` for its workers; ``data:``
  for the WebAssembly and images it fetches from inside itself; and
  ``style-src 'unsafe-inline'``, because Mantine, viser's interface library, inserts
  ``<style>`` elements as it runs. No script can be injected into that page: the only
  code it runs is its own.
"""

from __future__ import annotations

import base64
import functools
import hashlib

#: the participant's and the experimenter's pages, the JSON API and the static files
PAGE_POLICY = ("default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' data:; connect-src 'self'; "
               "frame-src 'self'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'")

#: the sha256 of viser 1.1.1's inline code in its client page: the loader script in the page, and the module it
#: unpacks (base-88 and zstd) and inserts as an inline ``<script type="module">``
VISER_SCRIPTS = ("sha256-5iRcjB7VnwnYpbUpHa15FmjNIRu22hIQnvWuocHMxJw=",
                 "sha256-o/BTEGoB4UnTxqb+3RxwUFQZkWXpqUxouHkbDNrAkqE=")


def source_hash(code: str) -> str:
    """A CSP hash source for inline ``code``: ``sha256-`` and the base64 of its UTF-8 bytes' SHA-256."""
    return "sha256-" + base64.b64encode(hashlib.sha256(code.encode()).digest()).decode()


@functools.cache
def arm_policy() -> str:
    """The policy of viser's client page (``/arm/{key}/``): viser's code by its pinned hashes, ours by its own."""
    from ..arm.relay import PARTICIPANT_SCRIPT

    ours = PARTICIPANT_SCRIPT.split(">", 1)[1].rsplit("</script>", 1)[0]  # the script element's text
    scripts = " ".join(f"'{h}'" for h in (*VISER_SCRIPTS, source_hash(ours)))
    return (f"default-src 'none'; script-src 'self' 'unsafe-eval' {scripts}; style-src 'self' 'unsafe-inline'; "
            "img-src 'self' data:; connect-src 'self' data:; worker-src blob:; base-uri 'none'; form-action 'none'; "
            "frame-ancestors 'self'")


_SET = (b"content-security-policy", b"x-content-type-options", b"referrer-policy")


class SecurityHeaders:
    """ASGI middleware: the module's headers on every HTTP response, the policy chosen by the path (under the
    ``root_path`` a proxy's prefix sets)."""

    def __init__(self, app) -> None:
        self.app = app

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        path, root = scope["path"], scope.get("root_path", "")
        if root and path.startswith(root):
            path = path[len(root):]
        policy = (arm_policy() if path.startswith("/arm/") else PAGE_POLICY).encode()

        async def send_with_headers(message) -> None:
            if message["type"] == "http.response.start":
                headers = [(k, v) for k, v in message.get("headers", ()) if k.lower() not in _SET]
                if not any(k.lower() == b"cache-control" for k, _ in headers):
                    headers.append((b"cache-control", b"no-store"))
                headers += [(b"content-security-policy", policy), (b"x-content-type-options", b"nosniff"),
                            (b"referrer-policy", b"no-referrer")]
                message = {**message, "headers": headers}
            await send(message)

        await self.app(scope, receive, send_with_headers)
