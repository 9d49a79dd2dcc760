// The entry link's page (/join?PROLIFIC_PID=…&STUDY_ID=…&SESSION_ID=…): join once, keep the token, go to the
// study.
// The token this browser got when it joined is kept in localStorage, per external ID, so opening the entry link
// again here resumes; any other browser is refused by the server and needs the private link from the experimenter.
"use strict";

const KEPT = "asq-joined";  // localStorage: { external ID: token }
const screen = document.getElementById("screen");

function kept() {
  try { return JSON.parse(localStorage.getItem(KEPT) || "{}") || {}; } catch (e) { return {}; }
}

function keep(id, token) {
  const all = kept();
  all[id] = token;
  localStorage.setItem(KEPT, JSON.stringify(all));
}

function say(title, text) {
  screen.replaceChildren(el("div", { class: "card", id: "join-message" }, el("h2", {}, title), el("p", {}, text)));
}

async function post(token) {
  // over the study's joining rate (a platform's launch, a lab behind one address) the server says when to try
  // again: wait and retry, for up to about ten minutes
  for (let attempt = 0; ; attempt++) {
    try {
      return await call("POST", `api/join${location.search}`, token ? { "X-Token": token } : {});
    } catch (e) {
      if (e.status !== 429 || attempt >= 20) throw e;
      const wait = Math.min(60, Math.max(1, e.retryAfter || 5));
      say("Many people are joining at once", `Trying again in ${wait} s: please keep this page open.`);
      await new Promise(done => setTimeout(done, wait * 1000));
    }
  }
}

async function join() {
  let info;
  try {
    info = await call("GET", "api/join", {});
  } catch (e) { say("This link does not work", e.message); return; }
  document.getElementById("title").textContent = info.title;
  document.title = info.title;
  const id = new URLSearchParams(location.search).get(info.id_parameter) || "";
  const token = kept()[id] || "";
  let joined;
  try {
    joined = await post(token);
  } catch (e) {
    // another tab of this browser may have joined with this ID a moment ago: use the token it kept
    await new Promise(done => setTimeout(done, 500));
    const now = kept()[id] || "";
    if (e.status === 409 && now && now !== token) {
      try { joined = await post(now); } catch (again) { e = again; }
    }
    if (!joined) {
      const title = e.status === 403 ? "Joining is closed" : e.status === 409 ? "Already joined elsewhere"
        : "This link does not work";
      say(title, e.message);
      return;
    }
  }
  keep(joined.external_id, joined.token);
  location.replace(`./#token=${encodeURIComponent(joined.token)}`);  // the participant page, beside /join
}

join();
