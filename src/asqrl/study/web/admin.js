// The experimenter's page: add participants, watch everyone's progress live, upload a real arm's bags,
// fetch the rollout for the lab's controller, download the data; for online recruitment the entry link, closing
// and opening joining, each participant's external ID, consent and drop-out, and re-issuing a private link.
// Every call carries the admin token.
"use strict";

let token = tokenFromLink("asq-admin");
const headers = () => ({ "X-Admin-Token": token });
const errorNode = document.getElementById("error");
let study = null;
let recruitment = null;

// "1 participant", "2 participants"
function plural(n, word) { return `${n} ${word}${n === 1 ? "" : "s"}`; }

// a link and its Copy button: to the clipboard where the browser allows it (HTTPS, or this machine), else the link
// is selected for Ctrl+C (plain HTTP from another machine has no clipboard API) and the table holds still meanwhile
function copyable(text, id) {
  const code = el("code", { class: "link" }, text);
  // the link itself opens it (in a new tab: this page keeps its place)
  const link = el("a", { href: text, target: "_blank", rel: "noreferrer noopener", ...(id ? { id } : {}) }, code);
  const button = el("button", { class: "copy", type: "button", onclick: async () => {
    const said = document.getElementById("copied");
    try {
      await navigator.clipboard.writeText(text);
      said.textContent = "Copied the link.";
    } catch (e) {
      const range = document.createRange();
      range.selectNodeContents(code);
      const selection = window.getSelection();
      selection.removeAllRanges();
      selection.addRange(range);
      said.textContent = "The link is selected: press Ctrl+C (⌘C) to copy it.";
    }
  } }, "Copy");
  return el("span", { class: "copyable" }, link, button);
}

// is some text on this page selected (a link, for copying)? The table is not redrawn under it meanwhile
function selecting() {
  const selection = window.getSelection();
  return selection && !selection.isCollapsed && document.getElementById("people").contains(selection.anchorNode);
}

// The participant's page is this page's folder: `/` here, or `/asq/` behind a proxy at that prefix
function linkFor(p) { return `${new URL(".", location.href).href}#token=${p.token}`; }

// its width set through the element's style object: the page's policy refuses a style attribute
function progressBar(p) {
  const bar = el("div");
  bar.style.width = `${Math.round(100 * p.step / p.steps)}%`;
  return bar;
}

function describe(p, dropout) {
  if (p.done) return el("span", { class: "done" }, "finished");
  if (p.consent === "declined") return el("span", { class: "status" }, "declined consent");
  if (dropout) {
    return el("span", { class: "error dropout" }, `dropped out? (no answer for ${Math.round(dropout.idle_minutes)} min)`);
  }
  const c = p.current;
  return [c.kind, c.condition, c.task].filter(Boolean).join(" · ");
}

function uploadCell(p) {
  if (p.done || !p.current || p.current.kind !== "demonstration" || study.arm !== "real") return "";
  const input = el("input", { type: "file", accept: ".mcap,.db3,.zip", "data-participant": p.participant });
  input.addEventListener("change", async () => {
    const file = input.files[0];
    if (!file) return;
    const kind = file.name.split(".").pop().toLowerCase();
    errorNode.textContent = "";
    try {
      const reply = await fetch(`api/admin/participants/${p.participant}/recording?kind=${encodeURIComponent(kind)}`,
                                { method: "POST", headers: { ...headers(), "Content-Type": "application/octet-stream" },
                                  body: file });
      if (!reply.ok) throw new Error((await reply.json()).detail);
      refresh();
    } catch (e) { errorNode.textContent = `participant ${p.participant}: ${e.message}`; }
  });
  return el("label", { class: "status" }, "bag: ", input);
}

function consentCell(p) {
  return { agreed: "consented", declined: "declined" }[p.consent] || "not yet";
}

function reissueButton(p) {
  if (p.done || p.consent === "declined") return "";
  return el("button", { class: "reissue", onclick: async () => {
    if (!confirm(`A new private link for participant ${p.participant}? Their current link stops working.`)) return;
    try {
      const fresh = await call("POST", `api/admin/participants/${p.participant}/link`, headers());
      document.getElementById("new-link").replaceChildren(`Participant ${p.participant}'s new link: `,
        copyable(linkFor(fresh), "reissued-link"));
      refresh();
    } catch (e) { errorNode.textContent = e.message; }
  } }, "New link");
}

function showRecruitment(r) {
  recruitment = r;
  document.getElementById("recruitment").hidden = !r.configured;
  if (!r.configured) return;
  // the entry link, beside this page: /join here, /asq/join behind a proxy at /asq
  const entry = `${new URL(".", location.href).href}${r.link.replace(/^\//, "")}`;
  if (document.getElementById("entry-link").textContent !== entry) {
    document.getElementById("entry-link").replaceWith(copyable(entry, "entry-link"));
  }
  document.getElementById("joining-state").textContent = r.open ? "Joining is open." : "Joining is closed.";
  document.getElementById("joining").textContent = r.open ? "Close joining" : "Open joining";
  document.getElementById("placeholders").textContent = r.placeholders.length
    ? `The study file still has placeholder codes (${r.placeholders.join(", ")}): replace them with the platform's.`
    : "";
}

async function refresh() {
  if (selecting()) return;  // a link being copied: the next refresh comes in 2 s
  try {
    const people = await call("GET", "api/admin/participants", headers());
    showRecruitment(await call("GET", "api/admin/recruitment", headers()));
    const dropouts = Object.fromEntries(recruitment.dropouts.map(d => [d.participant, d]));
    const rows = people.map(p => el("tr", { "data-participant": p.participant },
      el("td", {}, String(p.participant)),
      el("td", { class: "external" }, p.external_id || ""),
      el("td", { class: "consent" }, consentCell(p)),
      el("td", {}, p.conditions.length ? p.conditions.join(" → ") : "at consent"),
      el("td", {}, el("div", { class: "progress" }, progressBar(p)), `${p.step}/${p.steps}`),
      el("td", {}, describe(p, dropouts[p.participant])),
      el("td", {}, copyable(linkFor(p))),
      el("td", {}, reissueButton(p), uploadCell(p))));
    document.getElementById("people").replaceChildren(...rows);
    const finished = people.filter(p => p.done).length;
    const declined = people.filter(p => p.consent === "declined").length;
    document.getElementById("summary").textContent = `${plural(people.length, "participant")}, ${finished} finished` +
      (declined ? `, ${declined} declined` : "") +
      (recruitment.dropouts.length ? `, ${recruitment.dropouts.length} dropped out` : "");
  } catch (e) { errorNode.textContent = e.message; }
}

async function start() {
  try {
    study = await call("GET", "api/admin/study", headers());
  } catch (e) {
    document.getElementById("login").hidden = false;
    document.getElementById("panel").hidden = true;
    if (token) document.getElementById("login-error").textContent = e.message;
    return;
  }
  document.getElementById("login").hidden = true;
  document.getElementById("panel").hidden = false;
  document.getElementById("study-warnings").textContent = (study.placeholders || []).includes("information")
    ? "The study file's information for participants ([study] information) is still the placeholder: write " +
      "yours there; participants read it on the consent screen before they agree." : "";
  const rollouts = document.getElementById("rollouts");
  rollouts.replaceChildren(...(study.rollout_tasks.length ? [el("span", { class: "status" }, "Rollout for the robot: ")] : []),
    ...study.rollout_tasks.map(task => el("button", { "data-task": task, onclick: () =>
      download(`api/admin/rollout/${encodeURIComponent(task)}?format=csv`, headers(), `rollout-${task}.csv`)
        .catch(e => { errorNode.textContent = e.message; }) }, task)));
  refresh();
  setInterval(refresh, 2000);
}

document.getElementById("add").addEventListener("click", async () => {
  try {
    const p = await call("POST", "api/admin/participants", headers());
    document.getElementById("new-link").replaceChildren(`Participant ${p.participant} (order at consent): `,
      copyable(linkFor(p), "new-participant-link"));
    refresh();
  } catch (e) { errorNode.textContent = e.message; }
});
document.getElementById("joining").addEventListener("click", async () => {
  try {
    const state = await call("POST", "api/admin/recruitment", headers(), { open: !recruitment.open });
    showRecruitment({ ...recruitment, ...state });
  } catch (e) { errorNode.textContent = e.message; }
});
document.getElementById("export").addEventListener("click", () =>
  download("api/admin/export", headers(), "study-export.zip").catch(e => { errorNode.textContent = e.message; }));
document.getElementById("token-go").addEventListener("click", () => {
  token = document.getElementById("token-input").value.trim();
  sessionStorage.setItem("asq-admin", token);
  start();
});

start();
