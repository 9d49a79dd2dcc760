// What both pages share: the token from the link's fragment (it never leaves the browser in a URL), JSON calls.
// Every URL is relative to the page (`api/…`, `static/…`), so the pages work at `/` and behind a proxy at `/asq/`.
"use strict";

// The token is kept in this tab's sessionStorage (a reload resumes) and taken out of the address bar and the
// tab's history at once, so that it is not shown on screen, shared with the page's URL or left for the next user.
function tokenFromLink(storageKey) {
  const hash = new URLSearchParams(location.hash.slice(1));
  const token = hash.get("token");
  if (token) {
    sessionStorage.setItem(storageKey, token);
    hash.delete("token");
    const rest = hash.toString();
    history.replaceState(history.state, "", location.pathname + location.search + (rest ? `#${rest}` : ""));
  }
  return token || sessionStorage.getItem(storageKey) || "";
}

async function call(method, path, headers, body) {
  const options = { method, headers: { ...headers } };
  if (body !== undefined) {
    options.headers["Content-Type"] = "application/json";
    options.body = JSON.stringify(body);
  }
  const reply = await fetch(path, options);
  let data = null;
  try { data = await reply.json(); } catch (e) { data = null; }
  if (!reply.ok) {
    const detail = data && data.detail;
    const text = Array.isArray(detail) ? detail.map(d => d.msg).join("; ") : (detail || reply.statusText);
    const error = new Error(text);
    error.status = reply.status;
    error.retryAfter = Number(reply.headers.get("Retry-After")) || 0;  // seconds, where the server says (429, 503)
    throw error;
  }
  return data;
}

function el(tag, attrs, ...children) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs || {})) {
    if (key === "class") node.className = value;
    else if (key.startsWith("on")) node.addEventListener(key.slice(2), value);
    else if (value !== false && value !== undefined && value !== null) node.setAttribute(key, value === true ? "" : value);
  }
  for (const child of children.flat()) {
    if (child !== null && child !== undefined) node.append(child.nodeType ? child : document.createTextNode(String(child)));
  }
  return node;
}

async function download(path, headers, filename) {
  const reply = await fetch(path, { headers });
  if (!reply.ok) {
    let detail = reply.statusText;
    try { detail = (await reply.json()).detail; } catch (e) { /* not JSON */ }
    throw new Error(detail);
  }
  const url = URL.createObjectURL(await reply.blob());
  const a = el("a", { href: url, download: filename });
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10000);
}
