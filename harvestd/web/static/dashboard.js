// The harvestd dashboard: live state over server-sent events (read with fetch, so the token
// can go in a header), commands as the control socket's requests (POST /api/request).
"use strict";

const TOKEN_KEY = "harvestd.token";
const PICKS_SHOWN = 8;
const $ = (id) => document.getElementById(id);

let token = localStorage.getItem(TOKEN_KEY) || "";
let info = null;
let frameKey = null;
let frameUrl = null;
let attemptsSeen = -1;
let traceShown = null;

// A token in the URL's fragment (#token=...) is kept, then taken out of the address bar.
(function tokenFromFragment() {
  const match = location.hash.match(/(?:^#|&)token=([^&]+)/);
  if (match) {
    token = decodeURIComponent(match[1]);
    localStorage.setItem(TOKEN_KEY, token);
    history.replaceState(null, "", location.pathname + location.search);
  }
})();

function headers(extra) {
  const out = Object.assign({}, extra || {});
  if (token) out.Authorization = "Bearer " + token;
  return out;
}

async function getJSON(path) {
  const response = await fetch(path, { headers: headers(), cache: "no-store" });
  const body = await response.json();
  if (!response.ok) throw new Error(body.error ? body.error.message : response.statusText);
  return body;
}

function say(text, kind) {
  const message = $("message");
  message.textContent = text;
  message.dataset.kind = kind || "info";
}

// -- commands ----------------------------------------------------------------------------

async function command(request) {
  const name = request.request;
  say(name + " ...", "info");
  let response, body;
  try {
    response = await fetch("/api/request", {
      method: "POST",
      headers: headers({ "Content-Type": "application/json" }),
      body: JSON.stringify(request),
    });
    body = await response.json();
  } catch (error) {
    say(name + ": no answer from harvestd (" + error.message + ")", "error");
    return;
  }
  if (body.ok) {
    say(name + ": " + summary(name, body), "ok");
  } else {
    const e = body.error || {};
    const kind = e.fault_kind ? " [" + e.fault_kind + "]" : "";
    say(name + " refused (" + response.status + " " + e.code + kind + "): " + e.message, "error");
  }
}

function summary(name, reply) {
  if (reply.records && reply.records.length) {
    return reply.records.map((r) => r.pick_id.slice(-4) + " " + r.outcome).join(", ");
  }
  if (name === "pick") return "no apple in view";
  if (reply.was_moving === false) return "nothing was moving; state " + reply.state;
  return "state " + reply.state;
}

for (const button of document.querySelectorAll("button[data-request]")) {
  button.addEventListener("click", () => {
    const request = { request: button.dataset.request };
    if (request.request === "estop") request.reason = "dashboard e-stop";
    command(request);
  });
}

$("pick-at-form").addEventListener("submit", (event) => {
  event.preventDefault();
  const at = ["at-x", "at-y", "at-z"].map((id) => Number($(id).value));
  command({ request: "pick", at: at });
});

$("token-form").addEventListener("submit", (event) => {
  event.preventDefault();
  token = $("token").value.trim();
  if (token) localStorage.setItem(TOKEN_KEY, token);
  else localStorage.removeItem(TOKEN_KEY);
  $("token").value = "";
  showToken();
  loadInitial();
  restartLive();
});

function showToken() {
  const where = info ? info.token_file : "http.token beside the control socket";
  $("token-state").textContent = token ? "commands enabled" : "commands need the token in " + where;
  $("token-state").dataset.set = token ? "true" : "false";
}

// -- the live stream ---------------------------------------------------------------------

let liveAbort = null;

function restartLive() {
  if (liveAbort) liveAbort.abort();
}

async function live() {
  let backoff = 500;
  for (;;) {
    liveAbort = new AbortController();
    try {
      const response = await fetch("/api/events", {
        headers: headers(), cache: "no-store", signal: liveAbort.signal,
      });
      if (!response.ok) throw new Error("HTTP " + response.status);
      setLink(true);
      backoff = 500;
      const reader = response.body.pipeThrough(new TextDecoderStream()).getReader();
      let buffer = "";
      for (;;) {
        const { value, done } = await reader.read();
        if (done) break;
        buffer += value;
        let end;
        while ((end = buffer.indexOf("\n\n")) >= 0) {
          handle(buffer.slice(0, end));
          buffer = buffer.slice(end + 2);
        }
      }
    } catch (error) {
      // reconnect below
    }
    setLink(false);
    await new Promise((resolve) => setTimeout(resolve, backoff));
    backoff = Math.min(backoff * 2, 5000);
  }
}

function setLink(up) {
  $("link").dataset.up = String(up);
  $("link").textContent = up ? "live" : "offline";
}

function handle(block) {
  let kind = "message";
  let data = "";
  for (const line of block.split("\n")) {
    if (line.startsWith("event: ")) kind = line.slice(7);
    else if (line.startsWith("data: ")) data += line.slice(6);
  }
  if (!data) return;
  const message = JSON.parse(data);
  if (kind === "state") showState(message);
  else if (kind === "session") showEvent(message);
}

function showEvent(event) {
  if (event.event === "state") {
    showStateName(event.state);
    $("phase").textContent = ""; // a phase of the new state starts after it
  } else if (event.event === "phase") {
    $("phase").textContent = event.status === "start" ? event.phase + " ..." : event.phase + " done";
  } else if (event.event === "record") {
    refreshPicks();
  }
}

// -- the state ---------------------------------------------------------------------------

function showStateName(state) {
  $("state").textContent = state;
  $("state").dataset.state = state;
}

function showState(view) {
  const s = view.status;
  showStateName(s.state);
  $("fault").textContent = s.fault ? s.fault + (s.fault_kind ? " [" + s.fault_kind + "]" : "") : "none";
  $("fault").dataset.fault = s.fault ? "true" : "false";
  $("reference").textContent = s.reference_valid
    ? "valid"
    : s.reference_lost
      ? "lost: " + s.reference_lost
      : "not homed since start";
  $("busy").textContent = s.busy || "nothing";
  const t = view.target_base_m;
  $("target").textContent = t ? "(" + t.map((v) => v.toFixed(3)).join(", ") + ") m" : "none";
  showJoints(s);
  showFrame(view.frame);
  showFaults(view.faults, s);
  const c = s.counts;
  $("counts").textContent = c.picked + " of " + c.attempts + " picked";
  $("outcomes").replaceChildren(
    ...Object.entries(c.outcomes).filter(([, n]) => n > 0).map(([outcome, n]) => {
      const chip = document.createElement("span");
      chip.className = "chip";
      chip.dataset.outcome = outcome;
      chip.textContent = outcome + " " + n;
      return chip;
    })
  );
  if (c.attempts !== attemptsSeen) {
    attemptsSeen = c.attempts;
    refreshPicks();
  }
}

function showJoints(s) {
  const q = s.joints;
  const feedback = s.feedback || {};
  $("feedback").textContent = feedback.ok ? "feedback ok" : "feedback: " + (feedback.error || "none");
  $("feedback").dataset.ok = String(Boolean(feedback.ok));
  if (!q || !info) return;
  const limits = info.limits;
  setJoint("joint-pan", q.pan_deg, limits.pan_deg, q.pan_deg.toFixed(1) + "°");
  setJoint("joint-tilt", q.tilt_deg, limits.tilt_deg, q.tilt_deg.toFixed(1) + "°");
  setJoint("joint-carriage", q.prismatic_m, limits.prismatic_m, (q.prismatic_m * 1000).toFixed(0) + " mm");
}

function setJoint(id, value, range, text) {
  const row = $(id);
  const share = (value - range[0]) / (range[1] - range[0]);
  row.querySelector("i").style.left = (100 * Math.min(1, Math.max(0, share))).toFixed(1) + "%";
  row.querySelector(".value").textContent = text;
}

async function showFrame(frame) {
  if (!frame) return;
  const n = frame.sightings.length;
  $("frame-caption").textContent =
    n + (n === 1 ? " apple" : " apples") + ", " + frame.seconds_ago.toFixed(0) + " s ago";
  if (frame.key === frameKey) return;
  frameKey = frame.key;
  try {
    const response = await fetch("/api/frame.jpg", { headers: headers(), cache: "no-store" });
    if (!response.ok) return;
    const url = URL.createObjectURL(await response.blob());
    $("frame").src = url;
    if (frameUrl) URL.revokeObjectURL(frameUrl);
    frameUrl = url;
  } catch (error) {
    frameKey = null; // try again with the next state
  }
}

function showFaults(faults, s) {
  const list = $("faults");
  if (!faults.length) return;
  list.replaceChildren(
    ...faults.slice().reverse().map((f) => {
      const item = document.createElement("li");
      const when = new Date(f.wall_time * 1000).toLocaleTimeString();
      item.dataset.kind = f.fault_kind || "";
      item.dataset.current = String(s.fault === f.fault);
      const kind = document.createElement("b");
      kind.textContent = f.fault_kind || f.state;
      item.append(when + " ", kind, " " + f.fault);
      return item;
    })
  );
}

// -- picks and the tracking figure ---------------------------------------------------------

let picksPending = false;

async function refreshPicks() {
  if (picksPending) return;
  picksPending = true;
  try {
    const body = await getJSON("/api/picks?limit=" + PICKS_SHOWN);
    $("picks").replaceChildren(...body.picks.map(pickRow));
    const traced = body.picks.find((p) => p.phases_s && p.phases_s.approach !== undefined);
    if (traced && traced.pick_id !== traceShown) await showTrace(traced.pick_id);
  } catch (error) {
    // shown again with the next record
  } finally {
    picksPending = false;
  }
}

function pickRow(p) {
  const row = document.createElement("tr");
  const cells = [
    p.pick_id.slice(-4),
    p.outcome + (p.fault_kind && p.outcome !== "stopped" ? " [" + p.fault_kind + "]" : ""),
    p.phases_s.approach !== undefined ? p.cycle_s.toFixed(2) + " s" : "",
    p.approach_error_m !== null ? (p.approach_error_m * 1000).toFixed(1) + " mm" : "",
  ];
  for (const text of cells) {
    const cell = document.createElement("td");
    cell.textContent = text;
    row.append(cell);
  }
  row.dataset.outcome = p.outcome;
  row.title = p.fault || p.pick_id;
  return row;
}

async function showTrace(pickId) {
  const record = await getJSON("/api/picks/" + encodeURIComponent(pickId));
  traceShown = pickId;
  const trace = record.trace;
  if (!trace || !trace.t_s.length) {
    $("trace-caption").textContent = pickId.slice(-4) + ": no trace recorded";
    return;
  }
  const t0 = trace.t_s[0];
  const t = trace.t_s.map((v) => v - t0);
  const mm = (series) => series.map((v) => v * 1000);
  const degS = (series) => series.map((v) => (v * 180) / Math.PI);
  chart($("trace-position"), t, [
    { values: mm(trace.y_m), cls: "y" },
    { values: mm(trace.y_ref_m), cls: "y ref" },
    { values: mm(trace.z_m), cls: "z" },
    { values: mm(trace.z_ref_m), cls: "z ref" },
  ]);
  chart($("trace-velocity"), t, [
    { values: degS(trace.pan_rad_s), cls: "pan" },
    { values: degS(trace.tilt_rad_s), cls: "tilt" },
  ]);
  const error = record.approach_error_m !== null ? (record.approach_error_m * 1000).toFixed(1) + " mm" : "n/a";
  $("trace-caption").textContent =
    "pick " + pickId.slice(-4) + ", " + record.outcome + ", final error " + error;
}

const SVG = "http://www.w3.org/2000/svg";

function svg(name, attributes, text) {
  const element = document.createElementNS(SVG, name);
  for (const [key, value] of Object.entries(attributes)) element.setAttribute(key, value);
  if (text !== undefined) element.textContent = text;
  return element;
}

// A line chart of several series over the same times, with its value and time ranges marked.
function chart(target, t, series) {
  const W = 320, H = 150, left = 40, right = 6, top = 6, bottom = 18;
  const all = series.flatMap((s) => s.values);
  let lo = Math.min(...all), hi = Math.max(...all);
  if (hi - lo < 1e-9) { lo -= 1; hi += 1; }
  const pad = (hi - lo) * 0.05;
  lo -= pad; hi += pad;
  const tMax = t[t.length - 1] || 1;
  const x = (v) => left + ((W - left - right) * v) / tMax;
  const y = (v) => top + ((H - top - bottom) * (hi - v)) / (hi - lo);
  const parts = [
    svg("rect", { x: left, y: top, width: W - left - right, height: H - top - bottom, class: "plot" }),
    svg("text", { x: left - 4, y: top + 10, class: "tick end" }, hi.toFixed(0)),
    svg("text", { x: left - 4, y: H - bottom, class: "tick end" }, lo.toFixed(0)),
    svg("text", { x: left, y: H - 4, class: "tick" }, "0 s"),
    svg("text", { x: W - right, y: H - 4, class: "tick end" }, tMax.toFixed(2) + " s"),
  ];
  if (lo < 0 && hi > 0) {
    parts.push(svg("line", { x1: left, x2: W - right, y1: y(0), y2: y(0), class: "zero" }));
  }
  for (const s of series) {
    const points = s.values.map((v, i) => x(t[i]).toFixed(1) + "," + y(v).toFixed(1)).join(" ");
    parts.push(svg("polyline", { points: points, class: "series " + s.cls }));
  }
  target.replaceChildren(...parts);
}

// -- start -------------------------------------------------------------------------------

async function loadInitial() {
  try {
    info = await getJSON("/api/info");
    showToken();
    showState(await getJSON("/api/state"));
  } catch (error) {
    say("cannot read the state: " + error.message, "error");
  }
}

showToken();
loadInitial().then(live);
