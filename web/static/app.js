// fusemap operator page: plain JavaScript, no build step, no dependencies.
// Talks to the service's /api/v1 (Bearer token; ?token= for EventSource and WebSocket).
"use strict";

(() => {
  const TOKEN_KEY = "fusemap.token";
  const API = "/api/v1";
  const DRIVE_PERIOD_MS = 100;
  const $ = (id) => document.getElementById(id);

  const ui = {
    token: null,
    info: null,
    sessions: [],
    selected: null,      // session id
    session: null,       // latest SessionPublic of the selected session
    events: null,        // EventSource
    fusion: null,        // last GET/PATCH fusion answer
    uploadSession: null, // session id of the upload being processed
    pollTimer: null,
  };

  // --- token -------------------------------------------------------------------------------
  function takeTokenFromUrl() {
    const url = new URL(window.location.href);
    const t = url.searchParams.get("token");
    if (t) {
      sessionStorage.setItem(TOKEN_KEY, t);
      url.searchParams.delete("token");
      history.replaceState(null, "", url.pathname + (url.search || "") + url.hash);
    }
    return sessionStorage.getItem(TOKEN_KEY);
  }

  function showSignin(message) {
    stopEvents();
    releaseDrive();
    if (ui.pollTimer) { clearInterval(ui.pollTimer); ui.pollTimer = null; }
    ui.token = null;
    sessionStorage.removeItem(TOKEN_KEY);
    $("app").hidden = true;
    $("signout").hidden = true;
    $("signin").hidden = false;
    $("signin-error").textContent = message || "";
    $("connection").textContent = "signed out";
    $("token-input").focus();
  }

  class Unauthorized extends Error {}

  // --- API ---------------------------------------------------------------------------------
  async function api(path, options = {}) {
    const headers = Object.assign({}, options.headers || {}, { Authorization: `Bearer ${ui.token}` });
    if (options.json !== undefined) {
      headers["Content-Type"] = "application/json";
      options = Object.assign({}, options, { body: JSON.stringify(options.json) });
    }
    const r = await fetch(API + path, Object.assign({}, options, { headers }));
    if (r.status === 401) {
      showSignin("The token was refused. Paste the token that fusemap serve printed.");
      throw new Unauthorized("401");
    }
    if (!r.ok) throw new Error(await problem(r));
    if (options.raw) return r;
    if (r.status === 204) return null;
    const type = r.headers.get("content-type") || "";
    return type.includes("json") ? r.json() : r.text();
  }

  async function problem(r) {
    let text = `${r.status} ${r.statusText}`;
    try {
      const body = await r.json();
      const d = body.detail !== undefined ? body.detail : body;
      if (typeof d === "string") text = d;
      else if (Array.isArray(d)) text = d.map((e) => (e.loc ? e.loc.filter((x) => x !== "body").join(".") + ": " : "") + (e.msg || JSON.stringify(e))).join("; ");
      else if (d && d.message) text = d.message;
      else text = JSON.stringify(d);
    } catch (_) { /* not JSON */ }
    return text;
  }

  function report(el, err) {
    if (err instanceof Unauthorized) return;
    $(el).textContent = err ? String(err.message || err) : "";
  }

  // --- sign-in -----------------------------------------------------------------------------
  async function signIn(token) {
    ui.token = token;
    sessionStorage.setItem(TOKEN_KEY, token);
    try {
      ui.info = await api("/info");
    } catch (e) {
      if (!(e instanceof Unauthorized)) showSignin(`Cannot reach the service: ${e.message}`);
      return;
    }
    $("signin").hidden = true;
    $("app").hidden = false;
    $("signout").hidden = false;
    $("connection").textContent = "connected";
    applyInfo(ui.info);
    await refreshSessions();
    if (!ui.pollTimer) ui.pollTimer = setInterval(refreshSessions, 2000);
  }

  function applyInfo(info) {
    $("version").textContent = info.version ? `v${info.version}` : "";
    const examples = info.source_examples || [];
    const list = $("source-examples");
    const chips = $("examples");
    list.replaceChildren();
    chips.replaceChildren();
    for (const ex of examples) {
      const o = document.createElement("option");
      o.value = ex;
      list.appendChild(o);
      const b = document.createElement("button");
      b.type = "button";
      b.className = "chip";
      b.textContent = ex;
      b.addEventListener("click", () => {
        $("source").value = ex;
        $("start-drive").checked = /[?&]drive=1/.test(ex);
      });
      chips.appendChild(b);
    }
    if (!$("source").value && examples.length) $("source").value = examples[0];
    for (const id of ["start-fusion", "fusion-mode"]) {
      const sel = $(id);
      sel.replaceChildren();
      for (const m of info.fusion_modes || []) {
        const o = document.createElement("option");
        o.value = m;
        o.textContent = m;
        sel.appendChild(o);
      }
    }
    if ((info.fusion_modes || []).includes("auto")) $("start-fusion").value = "auto";
    const vmax = Number(info.max_drive_speed_m_s) || 0.6;
    const wmax = Number(info.max_drive_turn_rad_s) || 1.2;
    const speed = $("drive-speed");
    const turn = $("drive-turn");
    speed.max = String(vmax);
    turn.max = String(wmax);
    if (Number(speed.value) > vmax) speed.value = String(vmax);
    if (Number(turn.value) > wmax) turn.value = String(wmax);
    showLimits();
    if (info.viewer_port) {
      ui.viewerSrc = `http://${location.hostname}:${info.viewer_port}/`;
      $("viewer-link").href = ui.viewerSrc;
      const embed = $("viewer-embed");
      const saved = localStorage.getItem("fusemap.embedViewer");
      // embedded by default where WebGL has a GPU; a software renderer in the same process as the
      // page would starve it (the status stops updating), so there the view opens in its own tab
      embed.checked = saved === null ? !softwareGL() : saved === "1";
      if (!embed.dataset.wired) {
        embed.dataset.wired = "1";
        embed.addEventListener("change", () => {
          localStorage.setItem("fusemap.embedViewer", embed.checked ? "1" : "0");
          showViewer();
        });
      }
      showViewer();
    }
  }

  function softwareGL() {
    try {
      const gl = document.createElement("canvas").getContext("webgl");
      if (!gl) return true;
      const ext = gl.getExtension("WEBGL_debug_renderer_info");
      const name = ext ? String(gl.getParameter(ext.UNMASKED_RENDERER_WEBGL)) : "";
      return /swiftshader|llvmpipe|softpipe|software/i.test(name);
    } catch (e) {
      return true;
    }
  }

  function showViewer() {
    const slot = $("viewer-slot");
    const frame = $("viewer-frame");
    if ($("viewer-embed").checked && ui.viewerSrc) {
      if (frame && frame.getAttribute("src") === ui.viewerSrc) return;
      slot.innerHTML = "";
      const f = document.createElement("iframe");
      f.id = "viewer-frame";
      f.dataset.testid = "viewer-frame";
      f.title = "fusemap live 3D view";
      f.src = ui.viewerSrc;
      slot.appendChild(f);
    } else if (frame) {
      slot.innerHTML = '<p class="viewer-note">The live view is open in its own tab (or tick <em>show here</em>).</p>';
    }
  }

  // --- sessions ----------------------------------------------------------------------------
  async function refreshSessions() {
    if (!ui.token) return;
    try {
      ui.sessions = await api("/sessions");
    } catch (e) {
      if (!(e instanceof Unauthorized)) $("connection").textContent = "service unreachable";
      return;
    }
    $("connection").textContent = "connected";
    renderSessions();
    if (ui.selected && !ui.sessions.some((s) => s.id === ui.selected)) select(null);
    else if (!ui.selected && ui.sessions.length) select(ui.sessions[ui.sessions.length - 1].id);
  }

  function renderSessions() {
    const ul = $("sessions");
    ul.replaceChildren();
    if (!ui.sessions.length) {
      const li = document.createElement("li");
      li.className = "muted small";
      li.textContent = "No sessions yet: start one from a source or upload a recording.";
      ul.appendChild(li);
      return;
    }
    for (const s of ui.sessions.slice().reverse()) {
      const li = document.createElement("li");
      li.dataset.id = s.id;
      li.dataset.testid = "session-item";
      li.setAttribute("data-testid", "session-item");
      li.className = s.id === ui.selected ? "selected" : "";
      const name = document.createElement("div");
      name.className = "name";
      name.textContent = s.name || s.id;
      const meta = document.createElement("div");
      meta.className = "muted small";
      meta.textContent = `${s.kind} · ${s.source} · ${s.frames} frames`;
      const st = document.createElement("span");
      st.className = `pill state-${s.state}`;
      st.textContent = s.state;
      st.setAttribute("data-testid", "session-state");
      li.append(st, name, meta);
      li.addEventListener("click", () => select(s.id));
      ul.appendChild(li);
    }
  }

  function select(id) {
    if (id === ui.selected) return;
    releaseDrive();
    stopEvents();
    ui.selected = id;
    ui.session = null;
    ui.fusion = null;
    $("report").replaceChildren();
    report("session-error", null);
    report("fusion-error", null);
    report("download-error", null);
    renderSessions();
    if (!id) { renderSession(null); return; }
    const s = ui.sessions.find((x) => x.id === id);
    renderSession(s || null);
    startEvents(id);
    loadFusion(id);
    loadPose(id);
  }

  function fmt(x, digits) {
    return typeof x === "number" && isFinite(x) ? x.toFixed(digits) : "–";
  }

  function renderSession(s) {
    ui.session = s;
    const has = !!s;
    $("session-title").textContent = has ? (s.name || s.id) : "No session selected";
    $("session-sub").textContent = has ? `${s.kind} · ${s.source} · fusion ${s.fusion}${s.ran_on ? " · on " + s.ran_on : ""}` : "";
    $("state").textContent = has ? s.state : "–";
    $("state").className = `value state-${has ? s.state : "none"}`;
    $("frames").textContent = has ? String(s.frames) : "0";
    $("fps").textContent = has ? fmt(s.fps, 1) : "–";
    const ts = has && s.tracking_state ? s.tracking_state : "–";
    $("tracking-state").textContent = ts;
    $("tracking-state").className = `value badge track-${ts}`;
    $("dropped").textContent = has ? String(s.dropped_frames || 0) : "0";
    $("progress").textContent = has && typeof s.progress === "number" ? `${Math.round(s.progress * 100)} %` : (has ? "live" : "–");
    $("lost-spans").textContent = has ? spans(s.lost_spans) : "–";
    $("session-error").textContent = has && s.error ? s.error : "";
    const active = has && (s.state === "running" || s.state === "queued");
    $("stop").disabled = !active;
    $("delete").disabled = !has;
    $("drive-card").classList.toggle("disabled", !(has && s.drive && active));
    $("drive-hint").textContent = has && s.drive
      ? (active ? "Arrow keys or WASD, or hold a button. Release = stop." : "The session has ended.")
      : "Start a session with 'drive' ticked (e.g. sim://lab?drive=1) to drive it.";
    document.querySelector("#fusion-form button[type=submit]").disabled = !active;
    if (has && ui.uploadSession === s.id) showUploadProgress(s);
  }

  function spans(list) {
    if (!list || !list.length) return "none";
    const last = list.slice(-2).map((p) => (p[0] === p[1] ? `${p[0]}` : `${p[0]}–${p[1]}`)).join(", ");
    const frames = list.reduce((n, p) => n + p[1] - p[0] + 1, 0);
    return list.length > 2 ? `${list.length} spans, ${frames} frames; last ${last}` : last;
  }

  async function loadPose(id) {
    try {
      const p = await api(`/sessions/${id}/pose`);
      if (id === ui.selected) renderPose(p);
    } catch (_) { /* 404 before the first frame */ }
  }

  function renderPose(p) {
    if (!p) return;
    const pos = p.position || (p.T_world_camera ? [0, 1, 2].map((i) => p.T_world_camera[i][3]) : null);
    $("pose-position").textContent = pos ? pos.map((v) => fmt(v, 3)).join(", ") : "–";
    const q = p.quaternion_wxyz;
    if (q) {
      const [w, x, y, z] = q;
      const yaw = Math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z));
      $("pose-yaw").textContent = `${fmt((yaw * 180) / Math.PI, 1)}°`;
    }
    const c = p.covariance;
    if (c && c.length >= 3) {
      const sig = [0, 1, 2].map((i) => Math.sqrt(Math.max(c[i][i], 0)));
      const total = Math.sqrt(sig.reduce((a, b) => a + b * b, 0));
      $("pose-sigma").textContent = `${fmt(total * 1000, 1)} mm (x ${fmt(sig[0] * 1000, 1)}, y ${fmt(sig[1] * 1000, 1)}, z ${fmt(sig[2] * 1000, 1)})`;
    } else {
      $("pose-sigma").textContent = "not estimated";
    }
    if (p.tracking_state) {
      $("tracking-state").textContent = p.tracking_state;
      $("tracking-state").className = `value badge track-${p.tracking_state}`;
    }
  }

  // --- live events -------------------------------------------------------------------------
  function startEvents(id) {
    const es = new EventSource(`${API}/sessions/${id}/events?token=${encodeURIComponent(ui.token)}`);
    ui.events = es;
    es.addEventListener("state", (ev) => {
      if (id !== ui.selected) return;
      const s = JSON.parse(ev.data);
      const i = ui.sessions.findIndex((x) => x.id === s.id);
      if (i >= 0) ui.sessions[i] = s; else ui.sessions.push(s);
      renderSession(s);
    });
    es.addEventListener("pose", (ev) => { if (id === ui.selected) renderPose(JSON.parse(ev.data)); });
    es.addEventListener("loop_closure", (ev) => {
      const d = JSON.parse(ev.data);
      $("session-sub").textContent += ` · loop ${d.frames[0]}↔${d.frames[1]}`;
    });
    es.addEventListener("end", () => {
      es.close();
      if (ui.events === es) ui.events = null;
      api(`/sessions/${id}`).then((s) => { if (id === ui.selected) renderSession(s); refreshSessions(); }).catch(() => {});
    });
    es.onerror = () => {
      if (es.readyState === EventSource.CLOSED) {
        // find out why: a refused token shows the sign-in form, anything else is retried by the poll
        api("/info").catch(() => {});
      }
    };
  }

  function stopEvents() {
    if (ui.events) { ui.events.close(); ui.events = null; }
  }

  // --- start, stop, delete -----------------------------------------------------------------
  async function startSession(ev) {
    ev.preventDefault();
    report("start-error", null);
    const source = $("source").value.trim();
    const body = { source, fusion: $("start-fusion").value || "auto", drive: $("start-drive").checked };
    try {
      const s = await api("/sessions", { method: "POST", json: body });
      ui.sessions.push(s);
      renderSessions();
      select(s.id);
    } catch (e) { report("start-error", e); }
  }

  async function stopSession() {
    if (!ui.selected) return;
    releaseDrive();
    try { renderSession(await api(`/sessions/${ui.selected}/stop`, { method: "POST" })); }
    catch (e) { report("session-error", e); }
  }

  async function deleteSession() {
    if (!ui.selected) return;
    const id = ui.selected;
    try {
      await api(`/sessions/${id}`, { method: "DELETE" });
      select(null);
      await refreshSessions();
    } catch (e) { report("session-error", e); }
  }

  // --- upload ------------------------------------------------------------------------------
  function setUpload(percent, text) {
    $("upload-progress").value = percent;
    $("upload-status").textContent = text;
  }

  function upload(ev) {
    ev.preventDefault();
    const file = $("upload-file").files[0];
    if (!file) { setUpload(0, "Choose a file first."); return; }
    const form = new FormData();
    form.append("file", file);
    const xhr = new XMLHttpRequest();
    xhr.open("POST", `${API}/uploads`);
    xhr.setRequestHeader("Authorization", `Bearer ${ui.token}`);
    xhr.upload.onprogress = (e) => {
      if (e.lengthComputable) setUpload(Math.round((100 * e.loaded) / e.total), `uploading ${Math.round((100 * e.loaded) / e.total)} %`);
    };
    xhr.onload = () => {
      if (xhr.status === 401) { showSignin("The token was refused."); return; }
      let body = {};
      try { body = JSON.parse(xhr.responseText); } catch (_) { /* not JSON */ }
      if (xhr.status < 200 || xhr.status >= 300) {
        const d = body.detail;
        setUpload(0, `upload refused: ${typeof d === "string" ? d : JSON.stringify(d || xhr.statusText)}`);
        return;
      }
      ui.uploadSession = body.session_id;
      setUpload(0, "uploaded; mapping 0 %");
      followUpload(body.session_id);
      refreshSessions().then(() => select(body.session_id));
    };
    xhr.onerror = () => setUpload(0, "upload failed: the service could not be reached");
    setUpload(0, "uploading 0 %");
    xhr.send(form);
  }

  // The job's progress, whichever session is selected meanwhile.
  async function followUpload(id) {
    while (ui.token && ui.uploadSession === id) {
      try { showUploadProgress(await api(`/sessions/${id}`)); }
      catch (e) { if (e instanceof Unauthorized) return; }
      await new Promise((r) => setTimeout(r, 500));
    }
  }

  function showUploadProgress(s) {
    if (s.id !== ui.uploadSession) return;
    if (s.state === "failed" || s.state === "interrupted" || s.state === "stopped") {
      setUpload($("upload-progress").value, `mapping ${s.state}${s.error ? ": " + s.error : ""}`);
      ui.uploadSession = null;
      return;
    }
    const p = s.state === "done" ? 100 : Math.round(100 * (s.progress || 0));
    setUpload(p, s.state === "done" ? "mapped 100 %" : (p >= 100 ? "mapping 100 %, writing the results" : `mapping ${p} %`));
    if (s.state === "done") ui.uploadSession = null;
  }

  // --- fusion ------------------------------------------------------------------------------
  async function loadFusion(id) {
    try {
      const f = await api(`/sessions/${id}/fusion`);
      if (id === ui.selected) renderFusion(f);
    } catch (e) {
      if (id === ui.selected) { $("fusion-params").replaceChildren(); $("fusion-state").textContent = "–"; }
    }
  }

  const PARAM_LABELS = {
    wheel_noise_per_sqrt_m: "wheel noise (/√m)",
    visual_translation_sigma_m: "visual σ translation (m)",
    visual_rotation_sigma_rad: "visual σ rotation (rad)",
    gate_chi2: "gate χ²",
    force_every: "forcing period (frames)",
  };

  function shortNumber(x) {
    return typeof x === "number" ? String(Number(x.toPrecision(6))) : String(x);
  }

  function renderFusion(f) {
    ui.fusion = f;
    if (f.mode) $("fusion-mode").value = f.mode;
    const box = $("fusion-params");
    box.replaceChildren();
    const ranges = f.ranges || {};
    for (const [name, value] of Object.entries(f.params || {})) {
      const label = document.createElement("label");
      label.textContent = PARAM_LABELS[name] || name;
      const input = document.createElement("input");
      input.type = "number";
      input.step = "any";
      input.name = name;
      input.setAttribute("data-testid", `fusion-param-${name}`);
      if (value !== null && value !== undefined) input.value = shortNumber(value);
      const r = ranges[name];
      if (r) { input.min = String(r[0]); input.max = String(r[1]); input.title = `${r[0]} – ${r[1]}`; }
      label.appendChild(input);
      box.appendChild(label);
    }
    const params = Object.entries(f.params || {}).map(([k, v]) => `${k}=${shortNumber(v)}`).join(", ");
    $("fusion-state").textContent = `${f.mode}${params ? " · " + params : ""}`;
  }

  async function applyFusion(ev) {
    ev.preventDefault();
    if (!ui.selected) return;
    report("fusion-error", null);
    const body = {};
    const mode = $("fusion-mode").value;
    if (!ui.fusion || mode !== ui.fusion.mode) body.mode = mode;
    const params = {};
    for (const input of $("fusion-params").querySelectorAll("input")) {
      if (input.value === "") continue;
      const v = Number(input.value);
      const old = ui.fusion && ui.fusion.params ? ui.fusion.params[input.name] : undefined;
      if (old === undefined || shortNumber(old) !== input.value.trim()) params[input.name] = v;
    }
    if (Object.keys(params).length) body.params = params;
    if (!Object.keys(body).length) { $("fusion-error").textContent = "Nothing changed."; return; }
    try { renderFusion(await api(`/sessions/${ui.selected}/fusion`, { method: "PATCH", json: body })); }
    catch (e) { report("fusion-error", e); }
  }

  // --- downloads and report ----------------------------------------------------------------
  const DOWNLOADS = {
    trajectory: ["trajectory?format=tum", "trajectory.tum"],
    "mesh-ply": ["mesh?format=ply", "mesh.ply"],
    "mesh-glb": ["mesh?format=glb", "mesh.glb"],
    report: ["report", "report.json"],
  };

  async function download(kind) {
    if (!ui.selected) { $("download-error").textContent = "Select a session first."; return; }
    report("download-error", null);
    const [path, name] = DOWNLOADS[kind];
    try {
      const r = await api(`/sessions/${ui.selected}/${path}`, { raw: true });
      const blob = await r.blob();
      const url = URL.createObjectURL(blob);
      const a = document.createElement("a");
      a.href = url;
      a.download = `${ui.session && ui.session.name ? ui.session.name : ui.selected}-${name}`;
      document.body.appendChild(a);
      a.click();
      a.remove();
      setTimeout(() => URL.revokeObjectURL(url), 60000);
    } catch (e) { report("download-error", e); }
  }

  async function showReport() {
    if (!ui.selected) return;
    const id = ui.selected;
    const box = $("report");
    report("download-error", null);
    try {
      const rep = await api(`/sessions/${id}/report`);
      box.replaceChildren();
      const pre = document.createElement("pre");
      pre.className = "summary";
      pre.setAttribute("data-testid", "report-summary");
      pre.textContent = JSON.stringify(rep.summary, null, 2);
      box.appendChild(pre);
      if (!(rep.plots || []).length) {
        const p = document.createElement("p");
        p.className = "muted small";
        p.textContent = "No plots: the recording has no ground truth.";
        box.appendChild(p);
      }
      for (const name of rep.plots || []) {
        const r = await api(`/sessions/${id}/report/plots/${encodeURIComponent(name)}`, { raw: true });
        const img = document.createElement("img");
        img.alt = name;
        img.title = name;
        img.setAttribute("data-testid", "report-plot");
        img.src = URL.createObjectURL(await r.blob());
        box.appendChild(img);
      }
    } catch (e) { report("download-error", e); }
  }

  // --- drive -------------------------------------------------------------------------------
  const KEYS = {
    ArrowUp: "forward", KeyW: "forward", ArrowDown: "back", KeyS: "back",
    ArrowLeft: "left", KeyA: "left", ArrowRight: "right", KeyD: "right",
  };
  const held = new Set();   // directions held by keys
  const pressed = new Set(); // directions held by on-screen buttons
  let driveTimer = null;
  let lastSent = "0,0";

  function showLimits() {
    $("drive-speed-value").textContent = `${Number($("drive-speed").value).toFixed(2)} m/s`;
    $("drive-turn-value").textContent = `${Number($("drive-turn").value).toFixed(1)} rad/s`;
  }

  function drivable() {
    const s = ui.session;
    return !!(ui.token && s && s.drive && (s.state === "running" || s.state === "queued"));
  }

  function currentCommand() {
    const dirs = new Set([...held, ...pressed]);
    const v = Number($("drive-speed").value);
    const w = Number($("drive-turn").value);
    let lin = 0;
    let ang = 0;
    if (dirs.has("forward")) lin += v;
    if (dirs.has("back")) lin -= v;
    if (dirs.has("left")) ang += w;
    if (dirs.has("right")) ang -= w;
    return [lin, ang];
  }

  // One drive request in flight at a time; a newer command replaces one still waiting, so a slow
  // link never delivers a queue of stale commands (the release's zero goes out next, not last).
  let driveInFlight = false;
  let drivePending = null;

  function sendDrive(lin, ang) {
    if (!ui.selected || !ui.token) return;
    $("drive-command").textContent = `${lin.toFixed(2)} m/s, ${ang.toFixed(2)} rad/s`;
    lastSent = `${lin},${ang}`;
    drivePending = { id: ui.selected, body: { linear_m_s: lin, angular_rad_s: ang } };
    if (!driveInFlight) flushDrive();
  }

  function flushDrive() {
    if (!drivePending) return;
    const { id, body } = drivePending;
    drivePending = null;
    driveInFlight = true;
    fetch(`${API}/sessions/${id}/drive`, {
      method: "POST",
      headers: { Authorization: `Bearer ${ui.token}`, "Content-Type": "application/json" },
      body: JSON.stringify(body),
      keepalive: true,
    }).then(async (r) => {
      if (r.status === 401) showSignin("The token was refused.");
      else if (!r.ok) $("session-error").textContent = `drive: ${await problem(r)}`;
    }).catch(() => {}).finally(() => { driveInFlight = false; flushDrive(); });
  }

  function driveTick() {
    const [lin, ang] = currentCommand();
    if (lin === 0 && ang === 0) {
      clearInterval(driveTimer);
      driveTimer = null;
      sendDrive(0, 0); // the release: a zero command at once
      return;
    }
    sendDrive(lin, ang);
  }

  function driveChanged() {
    updatePad();
    if (!drivable()) { releaseDrive(); return; }
    const [lin, ang] = currentCommand();
    if (lin === 0 && ang === 0) {
      if (driveTimer) { clearInterval(driveTimer); driveTimer = null; }
      if (lastSent !== "0,0") sendDrive(0, 0);
      return;
    }
    sendDrive(lin, ang);
    if (!driveTimer) driveTimer = setInterval(driveTick, DRIVE_PERIOD_MS);
  }

  function releaseDrive() {
    const wasMoving = held.size || pressed.size || driveTimer || lastSent !== "0,0";
    held.clear();
    pressed.clear();
    if (driveTimer) { clearInterval(driveTimer); driveTimer = null; }
    updatePad();
    if (wasMoving && ui.session && ui.session.drive) sendDrive(0, 0);
  }

  function updatePad() {
    const dirs = new Set([...held, ...pressed]);
    for (const b of document.querySelectorAll("#pad button")) b.classList.toggle("active", dirs.has(b.dataset.dir));
  }

  function typing(ev) {
    const t = ev.target;
    return t && (t.tagName === "INPUT" && t.type !== "range" && t.type !== "checkbox" || t.tagName === "TEXTAREA" || t.tagName === "SELECT");
  }

  document.addEventListener("keydown", (ev) => {
    const dir = KEYS[ev.code];
    if (!dir || typing(ev) || !drivable()) return;
    ev.preventDefault();
    if (!held.has(dir)) { held.add(dir); driveChanged(); }
  });
  document.addEventListener("keyup", (ev) => {
    const dir = KEYS[ev.code];
    if (!dir || !held.has(dir)) return;
    ev.preventDefault();
    held.delete(dir);
    driveChanged();
  });
  window.addEventListener("blur", releaseDrive);
  document.addEventListener("visibilitychange", () => { if (document.hidden) releaseDrive(); });
  window.addEventListener("pagehide", releaseDrive);

  for (const b of document.querySelectorAll("#pad button")) {
    const dir = b.dataset.dir;
    if (dir === "stop") {
      b.addEventListener("click", releaseDrive);
      continue;
    }
    const down = (ev) => { ev.preventDefault(); if (!drivable()) return; b.setPointerCapture && ev.pointerId !== undefined && b.setPointerCapture(ev.pointerId); pressed.add(dir); driveChanged(); };
    const up = () => { if (pressed.delete(dir)) driveChanged(); };
    b.addEventListener("pointerdown", down);
    b.addEventListener("pointerup", up);
    b.addEventListener("pointercancel", up);
    b.addEventListener("lostpointercapture", up);
  }
  $("drive-speed").addEventListener("input", showLimits);
  $("drive-turn").addEventListener("input", showLimits);

  // --- wiring ------------------------------------------------------------------------------
  $("signin-form").addEventListener("submit", (ev) => {
    ev.preventDefault();
    const t = $("token-input").value.trim();
    if (t) signIn(t);
  });
  $("signout").addEventListener("click", () => showSignin("Signed out."));
  $("start-form").addEventListener("submit", startSession);
  $("stop").addEventListener("click", stopSession);
  $("delete").addEventListener("click", deleteSession);
  $("refresh").addEventListener("click", refreshSessions);
  $("upload-form").addEventListener("submit", upload);
  $("fusion-form").addEventListener("submit", applyFusion);
  $("show-report").addEventListener("click", showReport);
  for (const b of document.querySelectorAll("[data-download]")) b.addEventListener("click", () => download(b.dataset.download));

  const token = takeTokenFromUrl();
  if (token) signIn(token);
  else showSignin("");
})();
