// The participant's page: one screen per step of the protocol, as the server describes it (GET /api/session).
// Every answer goes to POST /api/session; the server decides what comes next, so a reload resumes anywhere.
"use strict";

const token = tokenFromLink("asq-participant");
// this tab's id for itself (kept across a reload, not shared with another tab): the server lets one tab drive the arm
const tab = sessionStorage.getItem("asq-tab") ||
  Array.from(crypto.getRandomValues(new Uint8Array(12)), b => b.toString(16).padStart(2, "0")).join("");
sessionStorage.setItem("asq-tab", tab);
const headers = { "X-Token": token, "X-Tab": tab };
const screen = document.getElementById("screen");
const viewBox = document.getElementById("view-box");
const viewFrame = document.getElementById("view");
let current = null;
let poller = null;
// after a practice demonstration: how it went, shown on the next screen (reloads of it too, so kept in the tab's
// sessionStorage): {after: the demonstration's key, text, on: the key of the screen that shows it}
const NOTE = "asq-practice-note";

function setProgress(s) {
  if (s.title) {  // the study file's title, in the header and on the tab
    document.getElementById("title").textContent = s.title;
    document.title = s.title;
  }
  document.getElementById("bar").style.width = `${Math.round(100 * s.step / s.steps)}%`;
  const parts = [];
  if (s.position) parts.push(`Part ${s.position} of ${s.order.length}`);
  if (s.task_label) parts.push(s.task_label);  // "Task 1", never the task's name (its underspecified feature)
  document.getElementById("where").textContent = parts.join(" · ");
}

function robotFace() {  // drawn here: no emoji font is needed
  const face = el("div", { class: "face", "aria-hidden": "true" });
  face.innerHTML = '<svg width="40" height="40" viewBox="0 0 40 40"><line x1="20" y1="3" x2="20" y2="9" ' +
    'stroke="#5b6575" stroke-width="2"/><circle cx="20" cy="3" r="2.5" fill="#2f6fd6"/><rect x="5" y="9" ' +
    'width="30" height="24" rx="6" fill="#e8eef9" stroke="#5b6575" stroke-width="2"/><circle cx="14" cy="20" ' +
    'r="3.2" fill="#1d2430"/><circle cx="26" cy="20" r="3.2" fill="#1d2430"/><rect x="13" y="26" width="14" ' +
    'height="2.6" rx="1.3" fill="#5b6575"/></svg>';
  return face;
}

function card(...children) { return el("div", { class: "card" }, ...children); }

// the robot's bubble, as tall from the start as the longer of what it says first and what it says later, so that
// the buttons below it stay where they are when its words change (a click aimed at Continue must not miss)
function bubble(first, later) {
  const now = el("span", { class: "now" }, first);
  const after = el("span", { class: "after", "aria-hidden": "true" }, later);
  const node = el("div", { class: "bubble stack", id: "robot-says" }, now, after);
  node.say = (words) => { now.textContent = words; };
  return node;
}

// the 3D view's explanation in a Visual condition (the screen's "visual"), in words: what the trace's colours
// mean, where the feature counts and, while "Show me" plays, which path is which. A Visual condition names the
// feature, so these words may; the page says nothing of it elsewhere.
function legendWords(v) {
  if (v.legend) return v.legend;  // the payload's own words, where it has them
  const label = v.label || v.feature || "it";
  const region = v.region || {};
  const thing = (label.match(/\bthe\s+(?!.*\bthe\s).+$/) || [label])[0];  // "distance to the laptop": "the laptop"
  const cm = r => `${Math.round(100 * r)} cm`;
  const the = w => (/^the\s/.test(w) ? w : `the ${w}`);
  if (region.kind === "distance") {
    return { low: `close to ${thing}`, high: `far from ${thing}`,
             region: region.radius ? `within ${cm(region.radius)} of ${thing}, where ${the(label)} counts` : null };
  }
  if (region.kind === "height") {  // the values grow with the height (prefer = "high") or shrink ("low")
    let up = region.prefer === "high";
    if (!region.prefer) {  // no word on it: how the trace's values go with its height
      const t = v.trace || {}, z = (t.points || []).map(p => p[2]), vals = t.values || [];
      const mean = a => a.reduce((x, y) => x + y, 0) / (a.length || 1);
      const mz = mean(z), mv = mean(vals);
      up = z.reduce((c, zi, i) => c + (zi - mz) * ((vals[i] ?? mv) - mv), 0) >= 0;
    }
    const high = "high above the table", low = "low over the table";
    return { low: up ? low : high, high: up ? high : low,
             region: region.band ? `up to ${cm(region.band)} above the table, the height of the start and the targets` : null };
  }
  if (region.kind === "tilt" || region.kind === "alignment") return { low: "tilted", high: "upright", region: null };
  return { low: `low ${label}`, high: `high ${label}`, region: null };
}

// what the two paths of "Show me" are, in words: the scene labels them "if it mattered", "if it did not matter"
function pairWords(v) {
  const label = v.label || v.feature || "it";
  const the = /^the\s/.test(label) ? label : `the ${label}`;
  const pair = v.pair || {};
  const same = pair.matters && pair.ignored && pair.matters.row !== undefined && pair.matters.row === pair.ignored.row;
  return { matters: `If ${the} mattered, I would move like this (purple).`,
           ignored: "If it did not matter, I would move like this (teal).",
           // the payload's own sentence names pool rows and scales: for the record (explanations.csv), not for here
           done: same ? `Whether ${the} mattered or not, I would move the same way here.`
                      : `That was how I would move if ${the} mattered (purple), then if it did not (teal).` };
}

function swatch(kind) { return el("span", { class: `swatch ${kind}` }); }  // its colour is in the stylesheet

function explanationLegend(v) {
  const words = legendWords(v);
  return el("div", { class: "legend", id: "legend" },
    el("div", {}, "The coloured line is how I would move now:"),
    el("div", { class: "bar", "aria-hidden": "true" }),
    el("div", {}, swatch("low"), `red: ${words.low}`),
    el("div", {}, swatch("high"), `blue: ${words.high}`),
    words.region && v.region ? el("div", {}, swatch("region"), `orange: ${words.region}`) : null);
}

// "Show me": the robot plays the two ways it could move (if the feature mattered, if it did not), one after the
// other on the arm, the path being shown named in words beside it; the server records that it was played
function pairButton(s, err) {
  const showing = el("div", { class: "showing", id: "showing", "aria-live": "polite" });
  const show = el("button", { id: "show-pair", onclick: async () => {
    show.disabled = true;
    err.textContent = "";
    const mark = (which) => {  // the path being drawn, in words, with its colour in the view
      const words = which && pairWords(s.visual)[which];
      if (words) showing.replaceChildren(swatch(which === "matters" ? "rgb(118,42,131)" : "rgb(0,150,140)"), words);
    };
    try {
      let state = await call("POST", "api/arm/counterfactual", headers, { step: s.key });
      mark(state.showing);
      clearInterval(poller);
      poller = setInterval(async () => {  // cleared by the next screen, should the participant go on meanwhile
        try { state = await call("POST", "api/arm", headers); } catch (e) { return; }
        mark(state.showing);
        if (!state.playing) {
          clearInterval(poller);
          showing.replaceChildren(pairWords(s.visual).done);
          show.disabled = false;
          show.textContent = "Show me again";
        }
      }, 300);
    } catch (e) { err.textContent = e.message; show.disabled = false; }
  } }, "Show me");
  return [show, showing];
}

function errorLine() { return el("div", { class: "error", role: "alert" }); }

async function submit(answer, errorNode, button) {
  if (button) button.disabled = true;
  try {
    render(await call("POST", "api/session", headers, { step: current.key, answer }));
  } catch (e) {
    if (e.status === 409 && /another tab/.test(e.message)) { otherTab(errorNode); return; }
    if (e.status === 409) { await load(); return; }  // another tab moved on: show where the session is now
    errorNode.textContent = e.message;
    if (button) button.disabled = false;
  }
}

const DRAG_HINT = "Drag the blue square to move the cup over the table, the blue arrow to lift it, a ring to tilt " +
  "it. Drag the background to look around.";

async function showArm(on) {
  document.body.classList.toggle("with-arm", on);
  if (!on) { viewBox.hidden = true; return null; }
  const arm = await call("POST", "api/arm", headers);  // this tab drives the arm from now on
  if (viewFrame.dataset.src !== arm.view) {
    viewFrame.dataset.src = arm.view;
    viewFrame.src = arm.view;
    if (arm.views === 0) coverUntilShown();
  }
  viewBox.hidden = false;
  // the hint says what can be done in the view now: before the demonstrations, only looking around
  const drag = current && ["target", "demonstration"].includes(current.kind);
  document.getElementById("view-hint").textContent = drag ? DRAG_HINT : "Drag the background to look around.";
  return arm;
}

// a new 3D view is a blank white frame until its scene comes (seconds on a slow machine): it says so until the
// server has built the scene for a tab (the arm's state counts the tabs showing it), at most 30 s
async function coverUntilShown() {
  const cover = document.getElementById("view-loading");
  cover.hidden = false;
  const until = Date.now() + 30000;
  while (Date.now() < until) {
    await new Promise(done => setTimeout(done, 400));
    try {
      if ((await call("POST", "api/arm", headers)).views > 0) break;
    } catch (e) { break; }
  }
  cover.hidden = true;
}

document.getElementById("reset-view").addEventListener("click", async () => {
  try { await call("POST", "api/arm/view", headers); } catch (e) { /* the view comes back with the next screen */ }
});

// another tab took the arm over: this one says so, and can take it back
function otherTab(errorNode) {
  const here = el("button", { id: "use-here", onclick: async () => {
    try { await showArm(true); render(await call("GET", "api/session", headers)); } catch (e) { errorNode.textContent = e.message; }
  } }, "Use this tab instead");
  errorNode.replaceChildren("This study is open in another tab or window, which moves the arm now. Go on there, or ",
                            here);
}

const screens = {
  consent(s) {
    const err = errorLine();
    // Start is off (and looks it) until the box is ticked
    const go = el("button", { class: "primary", id: "next", disabled: true,
                              onclick: () => submit({ agree: true }, err, go) }, "Start");
    const box = el("input", { type: "checkbox", id: "agree", onchange: () => { go.disabled = !box.checked; } });
    // declining ends the study: asked twice, so that one slip of the mouse does not
    const sure = el("button", { id: "decline-confirm", hidden: true,
                                onclick: () => submit({ agree: false }, err, sure) }, "Yes, end the study here");
    const decline = el("button", { id: "decline", onclick: () => {
      decline.hidden = true;
      sure.hidden = false;
      err.textContent = "Not taking part ends the study now; you cannot come back to it.";
    } }, "I do not agree");
    // the study's information (paragraphs split at blank lines), its sheet if it has one, then the consent
    const information = (s.information || "").split(/\n\s*\n/).filter(p => p.trim()).map(p => el("p", {}, p));
    const sheet = s.information_sheet ? el("p", {}, el("a", { href: s.information_sheet, id: "information-sheet",
      target: "_blank", rel: "noreferrer" }, "The information sheet about this study")) : null;
    return card(el("h2", {}, "Consent"),
                information.length || sheet ? el("div", { class: "information", id: "information" }, information, sheet)
                                            : null,
                el("p", {}, s.text),
                el("label", { class: "choice" }, box, "I agree to take part"),
                el("div", { class: "actions" }, go, decline, sure), err);
  },
  demographics() {
    const age = el("input", { type: "number", id: "age", min: 18, max: 120, step: 1 });
    const gender = el("input", { type: "text", id: "gender", maxlength: 100 });
    const scale = [1, 2, 3, 4, 5, 6, 7].map(v => el("label", { class: "choice" },
      el("input", { type: "radio", name: "experience", value: v }), String(v)));
    const err = errorLine();
    const go = el("button", { class: "primary", id: "next", onclick: () => {
      const chosen = document.querySelector("input[name=experience]:checked");
      if (!age.value || !chosen) { err.textContent = "Please give your age and your experience with robots."; return; }
      submit({ age: Number(age.value), gender: gender.value, robot_experience: Number(chosen.value) }, err, go);
    } }, "Continue");
    return card(el("h2", {}, "About you"),
      el("div", { class: "field" }, el("span", {}, "Age"), age),
      el("div", { class: "field" }, el("span", {}, "Gender"), gender),
      el("div", { class: "field" }, el("span", {}, "How much experience do you have with robots? (1 none, 7 a lot)"),
         el("div", {}, scale)),
      el("div", { class: "actions" }, go), err);
  },
  introduction(s) {
    const err = errorLine();
    const go = el("button", { class: "primary", id: "next", onclick: () => submit({}, err, go) }, "I am ready");
    return card(el("h2", {}, `Part ${s.position}: ${s.condition}`),
      s.instructions ? el("p", {}, s.instructions) : null, el("p", {}, s.text),
      el("p", {}, "The robot should carry the mug while:"),
      el("ul", { class: "objectives" }, s.objectives.map(o => el("li", {}, o))),
      el("div", { class: "actions" }, go), err);
  },
  request(s) {
    const err = errorLine();
    const first = s.rollout && !s.visual ? (s.before_rollout || "This is how I think I should do it") : s.text;
    const said = bubble(first, s.text);
    const go = el("button", { class: "primary", id: "next", onclick: () => submit({}, err, go) }, "Continue");
    const body = card(el("h2", {}, s.task_label === "Practice" ? "Practice task" : "The robot asks"),
      el("div", { class: "robot" }, robotFace(), said),
      el("div", { class: "actions" }, go), err);
    if (s.visual) {  // the explanation in the 3D view, what it shows in words, and its "Show me"
      const [show, showing] = s.visual.pair ? pairButton(s, err) : [null, null];
      body.insertBefore(explanationLegend(s.visual), body.querySelector(".actions"));
      if (show) {
        body.querySelector(".actions").append(show);  // after Continue: its label changing never moves Continue
        body.insertBefore(showing, err);  // below the buttons: what it says never moves them
      }
      showArm(true).catch(e => { err.textContent = e.message; });
    } else if (s.rollout) {
      go.disabled = true;
      const show = el("button", { id: "play", onclick: async () => {
        show.disabled = true;
        try {
          await call("POST", "api/arm/play", headers);
          const wait = setInterval(async () => {
            const state = await call("POST", "api/arm", headers);
            if (!state.playing) {
              clearInterval(wait);
              said.say(s.text);
              go.disabled = false;
              show.disabled = false;
              show.textContent = "Show it again";
            }
          }, 400);
        } catch (e) { err.textContent = e.message; show.disabled = false; }
      } }, "Show me");
      body.querySelector(".actions").append(show);  // after Continue: "Show it again" is wider, Continue stays
      showArm(true).catch(e => { err.textContent = e.message; go.disabled = false; said.say(s.text); });
    }
    return body;
  },
  target(s) {
    const err = errorLine();
    let chosen = null;
    const go = el("button", { class: "primary", id: "next", disabled: true,
                              onclick: () => submit({ target: chosen }, err, go) }, "Continue");
    const buttons = s.targets.map(t => el("button", { "data-target": t, onclick: (e) => {
      chosen = t;
      buttons.forEach(b => b.classList.toggle("chosen", b === e.currentTarget));
      go.disabled = false;
      // the 3D view shows it at once, gold and ringed (without a view, as with a real arm, nothing to show)
      call("POST", "api/arm/preview", headers, { target: t }).catch(() => {});
    } }, t));
    return card(el("h2", {}, "Choose a target"),
      el("p", {}, "Where will you move the mug to? The targets are the blue marks with their letters in the view."),
      el("div", { class: "targets" }, buttons), el("div", { class: "actions" }, go), err,
      s.visual ? explanationLegend(s.visual) : null);
  },
  ask(s) {  // the robot asks first whether the feature matters; a No ends the task (the server says what follows)
    const err = errorLine();
    const answer = (matters) => async () => {
      yes.disabled = no.disabled = true;
      await submit({ matters }, err, matters ? yes : no);
      if (err.textContent) { yes.disabled = false; no.disabled = false; }
    };
    // alike, side by side: neither answer is the page's suggestion
    const yes = el("button", { class: "answer", id: "yes", onclick: answer(true) }, "Yes");
    const no = el("button", { class: "answer", id: "no", onclick: answer(false) }, "No");
    return card(el("h2", {}, s.task_label === "Practice" ? "Practice task" : "The robot asks"),
      el("div", { class: "robot" }, robotFace(), el("div", { class: "bubble", id: "robot-says" }, s.question)),
      el("div", { class: "actions answers", role: "group", "aria-label": "your answer" }, yes, no),
      el("p", { class: "status" }, "Yes: the robot then asks you to show it how. No: the robot leaves it out, " +
                                   "and this task ends here."), err);
  },
  demonstration(s) {
    const err = errorLine();
    const status = el("div", { class: "status", id: "take-status", "aria-live": "polite" });
    const heading = el("h2", {}, `Demonstration ${s.demo} of ${s.demonstrations}`);
    const goal = el("p", { class: "goal" }, "Move the mug to target ", el("strong", {}, s.target), ".");
    const said = s.said ? el("div", { class: "robot" }, robotFace(), el("div", { class: "bubble", id: "robot-says" }, s.said))
                        : null;
    if (s.arm === "real") {
      poller = setInterval(load, 2000);
      return card(heading, said, el("p", {}, `Please show the robot now: move the mug to target ${s.target}, guiding ` +
                                       "the arm by hand. Your experimenter records it; this page moves on by itself."),
        el("div", { class: "actions" }, status), err);
    }
    const record = el("button", { class: "record", id: "record" }, "● Record");
    const redo = el("button", { id: "redo", disabled: true }, "Redo");
    const go = el("button", { class: "primary", id: "submit", disabled: true }, "Submit this demonstration");
    const feedback = el("div", { class: "feedback", id: "take-check" });
    const confirm = el("div", { class: "confirm", id: "confirm", hidden: true });
    let ticker = null;
    let state = null;
    const show = (st) => {
      state = st;
      const take = st.take;
      const check = take && take.check;
      record.classList.toggle("on", st.recording);
      record.textContent = st.recording ? "■ Stop" : "● Record";
      redo.disabled = st.recording || !take;
      go.disabled = st.recording || !take || (check && !check.ok);
      confirm.hidden = true;
      feedback.className = "feedback";
      feedback.textContent = "";
      clearInterval(ticker);
      if (st.recording) {
        const started = Date.now();
        status.textContent = "Recording… move the cup to the target, then press Stop.";
        ticker = setInterval(() => {
          status.textContent = `Recording… ${((Date.now() - started) / 1000).toFixed(1)} s. Press Stop at the target.`;
        }, 200);
      } else if (take) {
        status.textContent = take.interrupted
          ? `Your recording stopped because ${take.interrupted} (${take.duration_s.toFixed(1)} s kept, not submitted).`
          : `Recorded ${take.duration_s.toFixed(1)} s.`;
        if (check && check.ok) {  // the server's words: at the practice, whether the cup stayed upright too
          feedback.classList.add("ok");
          feedback.textContent = `${take.feedback} Submit it, or redo it.`;
        } else if (check) {
          feedback.classList.add("bad");
          feedback.textContent = take.feedback || check.problem;
        }
      } else {
        status.textContent = "Press Record first, then drag the cup to the target, then press Stop.";
      }
    };
    const act = async (body) => {
      err.textContent = "";
      try { show(await call("POST", "api/arm/record", headers, body)); }
      catch (e) { if (e.status === 409 && /another tab/.test(e.message)) otherTab(err); else err.textContent = e.message; }
    };
    record.addEventListener("click", () => {
      if (state && state.recording) { act({ action: "stop" }); return; }
      const refused = state && state.take && state.take.check && !state.take.check.ok;
      if (state && state.take && !refused) {  // a new take throws this one away: asked first (not a refused one)
        confirm.replaceChildren(
          el("span", {}, `Record again? This throws away the take you recorded (${state.take.duration_s.toFixed(1)} s).`),
          el("button", { id: "confirm-record", onclick: () => act({ action: "start", discard: true }) }, "Yes, record again"),
          el("button", { id: "keep", onclick: () => { confirm.hidden = true; } }, "Keep it"));
        confirm.hidden = false;
        return;
      }
      act({ action: "start", discard: Boolean(refused) });
    });
    redo.addEventListener("click", () => act({ action: "redo" }));
    go.addEventListener("click", async () => {
      go.disabled = true;
      if (s.practice && state.take.feedback) {
        sessionStorage.setItem(NOTE, JSON.stringify({ after: s.key, text: `Practice demonstration ${s.demo}: ${state.take.feedback}` }));
      }
      await submit({ take: state.take.id }, err, go);  // the server records the take it holds, by its id
      if (/another tab/.test(err.textContent)) otherTab(err);
    });
    // another target, one button each (a list's drop-down is not drawn in every browser's screenshots, and was
    // missed with the mouse)
    const others = el("div", { class: "other-targets", role: "group", "aria-label": "another target" },
      (s.targets || []).filter(t => t !== s.target).map(t => el("button", { "data-other-target": t, onclick: async () => {
        try { render(await call("POST", "api/arm/target", headers, { target: t })); }
        catch (e) { err.textContent = e.message; }
      } }, t)));
    showArm(true).then(show).catch(e => { err.textContent = e.message; });
    // the buttons stay where they are whatever the robot says (a longer sentence must not move Record)
    // every button above what changes as the take goes (its status, its checks, a question): none of them moves
    return card(heading, goal,
      el("div", { class: "change-target" }, el("span", { class: "status" }, "Another target: "), others),
      el("div", { class: "actions" }, record, redo, go), confirm, status, feedback, err, said,
      s.visual ? explanationLegend(s.visual) : null);
  },
  emphasis(s) {
    const err = errorLine();
    const boxes = s.features.map(f => el("label", { class: "choice" },
      el("input", { type: "checkbox", name: "emphasised", value: f.name }), f.description));
    const go = el("button", { class: "primary", id: "next", onclick: () => {
      const chosen = [...document.querySelectorAll("input[name=emphasised]:checked")].map(b => b.value);
      submit({ emphasised: chosen }, err, go);
    } }, "Continue");
    return card(el("h2", {}, "What did you focus on?"),
      el("p", {}, "Which of these did you emphasise in your demonstrations of this task? Tick all that apply."),
      el("div", {}, boxes.map(b => el("div", {}, b))), el("div", { class: "actions" }, go), err);
  },
  tlx(s) {
    const err = errorLine();
    const sliders = {};
    const rows = s.scales.map(scale => {
      const value = el("span", { class: "value" }, "–");
      const input = el("input", { type: "range", min: 0, max: 100, step: 5, value: 50, class: "unset",
                                  name: scale.name, "aria-label": scale.title });
      const touched = () => {  // any position counts once touched, the middle (50) included
        input.classList.remove("unset");
        value.textContent = input.value;
        err.textContent = "";
      };
      for (const kind of ["input", "change", "pointerdown", "keydown"]) input.addEventListener(kind, touched);
      sliders[scale.name] = input;
      return el("div", { class: "tlx" }, el("div", {}, el("strong", {}, scale.title), " ", value),
        el("div", { class: "q" }, scale.question), input,
        el("div", { class: "anchors" }, el("span", {}, scale.low), el("span", {}, scale.high)));
    });
    const go = el("button", { class: "primary", id: "next", onclick: () => {
      const unset = s.scales.filter(scale => sliders[scale.name].classList.contains("unset"));
      if (unset.length) {
        err.textContent = `Please rate every scale: ${unset.map(scale => scale.title).join(", ")} ` +
          `${unset.length === 1 ? "is" : "are"} not rated yet.`;
        return;
      }
      submit(Object.fromEntries(Object.entries(sliders).map(([k, i]) => [k, Number(i.value)])), err, go);
    } }, "Continue");
    return card(el("h2", {}, `How was part ${s.position} (${s.condition})?`), el("div", { class: "tlx-grid" }, rows),
                el("div", { class: "actions" }, go), err);
  },
  preference(s) {
    const err = errorLine();
    const options = s.conditions.map(c => el("label", { class: "choice" },
      el("input", { type: "radio", name: "preference", value: c }), c));
    const reason = el("textarea", { id: "reason", maxlength: 5000 });
    const go = el("button", { class: "primary", id: "next", onclick: () => {
      const chosen = document.querySelector("input[name=preference]:checked");
      if (!chosen) { err.textContent = "Please choose one."; return; }
      submit({ preference: chosen.value, reason: reason.value }, err, go);
    } }, "Finish");
    return card(el("h2", {}, "Which way of teaching did you prefer?"), el("div", {}, options),
      el("div", { class: "field" }, el("span", {}, "Why?"), reason), el("div", { class: "actions" }, go), err);
  },
  done(s) { return card(el("h2", {}, "Thank you"), el("p", {}, s.text), ending(s.ending, "completion")); },
  declined(s) {
    return card(el("h2", {}, "You are not taking part"), el("p", {}, s.text), ending(s.ending, "no-consent"));
  },
};

let leaving = null;
// a joined participant's code, and after a few seconds the platform's page (its address from the study file only)
function ending(e, what) {
  if (!e) return null;
  const parts = [];
  if (e.code) parts.push(el("p", {}, `Your ${what} code: `, el("strong", { id: "ending-code" }, e.code)));
  if (e.url) {
    const back = e.platform ? `Taking you back to ${e.platform}` : "Taking you back";
    parts.push(el("p", { class: "status" }, `${back} in ${e.after_seconds} s… `,
                  el("a", { href: e.url, id: "ending-link", rel: "noreferrer" }, "go now")));
    clearTimeout(leaving);
    leaving = setTimeout(() => location.assign(e.url), 1000 * e.after_seconds);
  }
  return el("div", { id: "ending" }, parts);
}

function render(s) {
  clearInterval(poller);
  const kept = JSON.parse(sessionStorage.getItem(NOTE) || "null");
  const note = kept && kept.after !== s.key && (!kept.on || kept.on === s.key) ? kept.text : null;
  if (note) sessionStorage.setItem(NOTE, JSON.stringify({ ...kept, on: s.key }));
  else if (kept && kept.after !== s.key) sessionStorage.removeItem(NOTE);  // shown, and the screen is left
  current = s;
  setProgress(s);
  const armScreens = ["target", "demonstration"].includes(s.kind) || (s.kind === "request" && (s.rollout || s.visual));
  if (!armScreens || (s.kind === "demonstration" && s.arm === "real")) showArm(false);
  else if (s.kind !== "request" && s.kind !== "demonstration") showArm(true).catch(() => showArm(false));
  screen.replaceChildren((screens[s.kind] || (() => card(el("p", {}, `Unknown step ${s.kind}`))))(s));
  if (note) {  // how the last practice demonstration went: never above a screen's answers or buttons, which must sit
    // where they sit on the same screen after a task (above them, it put the emphasis boxes 64 px lower)
    const checks = screen.querySelector("#take-check");
    if (checks) checks.after(el("div", { class: "practice-note", id: "practice-note" }, note));
    else screen.append(el("div", { class: "card practice-note", id: "practice-note" }, note));
  }
  document.body.dataset.step = s.key || s.kind;
}

async function load() {
  if (!token) {
    screen.replaceChildren(card(el("h2", {}, "No link"), el("p", {}, "Open the private link your experimenter gave you.")));
    return;
  }
  try {
    const s = await call("GET", "api/session", headers);
    if (!current || s.key !== current.key || s.kind === "done") render(s);
  } catch (e) {
    if (e.status === 503) {  // the study is being prepared: wait and try again
      screen.replaceChildren(card(el("h2", {}, "One moment"), el("p", {}, e.message)));
      setTimeout(load, 5000);
      return;
    }
    screen.replaceChildren(card(el("h2", {}, "This link does not work"), el("p", {}, e.message)));
  }
}

load();
