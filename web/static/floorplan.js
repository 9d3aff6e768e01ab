// The 2D floor plan: the selected session's occupancy grid (GET .../occupancy, nav2's map.yaml +
// map.pgm), its trajectory and the robot's pose and heading, drawn on a 2D canvas (no WebGL, so it is
// what a browser without a GPU shows). A click on the plan sends a localization hint: a pose there
// with a large covariance (POST .../poses), heading along the drag, or the robot's current heading.

import { api } from "./api.js";
import { store } from "./store.js";

const REFRESH_MS = 3000;
const HINT_SIGMA_M = 1.0;  // the hint's position sigma: "about here"
const HINT_SIGMA_RAD = 0.6;

/** map.yaml's few keys (flat YAML, as the service writes it). */
export function parseMapYaml(text) {
  const out = {};
  for (const line of text.split("\n")) {
    const m = line.match(/^(\w+):\s*(.*)$/);
    if (!m) continue;
    const v = m[2].trim();
    out[m[1]] = v.startsWith("[") ? JSON.parse(v) : (isNaN(Number(v)) ? v : Number(v));
  }
  return out;
}

/** A binary (P5) PGM as {width, height, pixels (Uint8Array, top row first)}. */
export function parsePgm(buffer) {
  const bytes = new Uint8Array(buffer);
  const fields = [];
  let i = 0;
  const space = (c) => c === 32 || c === 9 || c === 10 || c === 13;
  while (fields.length < 4 && i < bytes.length) {
    while (i < bytes.length && space(bytes[i])) i++;
    if (bytes[i] === 35) { while (i < bytes.length && bytes[i] !== 10) i++; continue; }  // # comment
    let j = i;
    while (j < bytes.length && !space(bytes[j])) j++;
    fields.push(new TextDecoder().decode(bytes.subarray(i, j)));
    i = j;
  }
  if (fields[0] !== "P5") throw new Error("not a binary PGM");
  const width = Number(fields[1]), height = Number(fields[2]);
  return { width, height, pixels: bytes.subarray(i + 1, i + 1 + width * height) };
}

function yawOf(q) {  // wxyz
  const [w, x, y, z] = q;
  return Math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z));
}

export function mountFloorplan(root) {
  root.replaceChildren();
  const canvas = document.createElement("canvas");
  canvas.width = 480;
  canvas.height = 360;
  canvas.className = "floorplan";
  canvas.setAttribute("data-testid", "floorplan");
  canvas.title = "click to tell the robot roughly where it is in the saved map";
  const info = document.createElement("div");
  info.className = "muted small";
  info.setAttribute("data-testid", "floorplan-info");
  info.textContent = "No grid yet.";
  // the last hint's outcome on a line of its own: the grid's refresh rewrites the line above
  const hintLine = document.createElement("div");
  hintLine.className = "muted small";
  hintLine.setAttribute("data-testid", "floorplan-hint");
  root.append(canvas, info, hintLine);

  const state = { id: null, grid: null, traj: [], pose: null, timer: null, busy: false, down: null };
  const ctx = canvas.getContext("2d");
  const gridCanvas = document.createElement("canvas");

  // plan <-> canvas: the grid fitted into the canvas, north (+y) up
  function view() {
    const g = state.grid;
    if (!g) return null;
    const s = Math.min(canvas.width / g.width, canvas.height / g.height);
    return { s, ox: (canvas.width - g.width * s) / 2, oy: (canvas.height - g.height * s) / 2 };
  }
  function toCanvas(x, y) {
    const g = state.grid, v = view();
    const c = (x - g.origin[0]) / g.resolution, r = g.height - (y - g.origin[1]) / g.resolution;
    return [v.ox + c * v.s, v.oy + r * v.s];
  }
  function toPlan(px, py) {
    const g = state.grid, v = view();
    const c = (px - v.ox) / v.s, r = (py - v.oy) / v.s;
    return [g.origin[0] + c * g.resolution, g.origin[1] + (g.height - r) * g.resolution];
  }

  function draw() {
    ctx.fillStyle = "#cdcdcd";
    ctx.fillRect(0, 0, canvas.width, canvas.height);
    if (!state.grid) return;
    const v = view();
    ctx.imageSmoothingEnabled = false;
    ctx.drawImage(gridCanvas, v.ox, v.oy, state.grid.width * v.s, state.grid.height * v.s);
    if (state.traj.length > 1) {
      ctx.strokeStyle = "#2860e0";
      ctx.lineWidth = 2;
      ctx.beginPath();
      state.traj.forEach(([x, y], k) => { const [u, w] = toCanvas(x, y); if (k) ctx.lineTo(u, w); else ctx.moveTo(u, w); });
      ctx.stroke();
    }
    const p = state.pose;
    if (p) {
      const [u, w] = toCanvas(p.x, p.y);
      const len = Math.max(10, 0.4 / state.grid.resolution * v.s);
      ctx.strokeStyle = ctx.fillStyle = "#dc1e1e";
      ctx.lineWidth = 3;
      ctx.beginPath();
      ctx.moveTo(u, w);
      ctx.lineTo(u + Math.cos(p.yaw) * len, w - Math.sin(p.yaw) * len);
      ctx.stroke();
      ctx.beginPath();
      ctx.arc(u, w, 5, 0, 2 * Math.PI);
      ctx.fill();
    }
    canvas.dataset.robot = p ? `${p.x.toFixed(3)},${p.y.toFixed(3)},${p.yaw.toFixed(3)}` : "";
  }

  function setGrid(meta, pgm) {
    gridCanvas.width = pgm.width;
    gridCanvas.height = pgm.height;
    const g = gridCanvas.getContext("2d");
    const img = g.createImageData(pgm.width, pgm.height);
    for (let k = 0; k < pgm.pixels.length; k++) {
      const val = pgm.pixels[k];
      img.data[4 * k] = img.data[4 * k + 1] = img.data[4 * k + 2] = val === 254 ? 255 : val;
      img.data[4 * k + 3] = 255;
    }
    g.putImageData(img, 0, 0);
    let known = 0;
    for (const val of pgm.pixels) if (val !== 205) known++;
    state.grid = { width: pgm.width, height: pgm.height, resolution: meta.resolution, origin: meta.origin, known };
    canvas.dataset.cells = String(known);
    info.textContent = `${pgm.width} x ${pgm.height} cells at ${meta.resolution} m, ${known} known; origin ${meta.origin.slice(0, 2).map((a) => a.toFixed(2)).join(", ")}`;
  }

  async function refresh() {
    const id = state.id;
    if (!id || state.busy) return;
    state.busy = true;
    try {
      const [yamlText, pgmResp, traj] = await Promise.all([
        api(`/sessions/${id}/occupancy?format=yaml`),
        api(`/sessions/${id}/occupancy?format=pgm`, { raw: true }),
        api(`/sessions/${id}/trajectory?format=json`).catch(() => null),
      ]);
      if (id !== state.id) return;
      setGrid(parseMapYaml(typeof yamlText === "string" ? yamlText : String(yamlText)), parsePgm(await pgmResp.arrayBuffer()));
      if (traj && traj.positions) state.traj = traj.positions.map((q) => [q[0], q[1]]);
      draw();
    } catch (e) {
      if (id === state.id && !state.grid) { info.textContent = `No grid yet (${e.message}).`; state.missing = true; }
    } finally {
      state.busy = false;
    }
  }

  function follow(id) {
    if (state.timer) { clearInterval(state.timer); state.timer = null; }
    Object.assign(state, { id, grid: null, traj: [], pose: null, missing: false });
    canvas.dataset.cells = "0";
    info.textContent = id ? "Waiting for the grid…" : "No session selected.";
    hintLine.textContent = "";
    draw();
    if (!id) return;
    refresh();
    state.timer = setInterval(() => {
      const s = store.session;
      // finished: its grid is final (or it has none)
      if (s && s.id === state.id && s.state !== "running" && (state.grid || state.missing)) return;
      refresh();
    }, REFRESH_MS);
  }

  async function hint(x, y, yaw) {
    const id = state.id;
    if (!id) return;
    const c = [0, 1, 2, 3, 4, 5].map((i) => [0, 1, 2, 3, 4, 5].map((j) => (i !== j ? 0 : (i < 3 ? HINT_SIGMA_M ** 2 : HINT_SIGMA_RAD ** 2))));
    const z = state.pose ? state.pose.z : 0.4;
    // the camera's axes: z forward along the heading, x to its right, y down (R = Rz(yaw) @ R0)
    const R = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]];
    const cy = Math.cos(yaw), sy = Math.sin(yaw);
    const M = R.map((_, i) => [0, 1, 2].map((j) => (i === 0 ? cy * R[0][j] - sy * R[1][j] : i === 1 ? sy * R[0][j] + cy * R[1][j] : R[2][j])));
    const T = [[...M[0], x], [...M[1], y], [...M[2], z], [0, 0, 0, 1]];
    try {
      await api(`/sessions/${id}/poses`, { method: "POST", json: { T, covariance: c, frame_id: "map" } });
      if (id !== state.id) return;
      hintLine.textContent = `Hint sent: about (${x.toFixed(2)}, ${y.toFixed(2)}) m, heading ${(yaw * 180 / Math.PI).toFixed(0)}°.`;
      canvas.dataset.hint = `${x.toFixed(3)},${y.toFixed(3)}`;
    } catch (e) {
      if (id === state.id) hintLine.textContent = `Hint refused: ${e.message}`;
    }
  }

  // pointer positions in the canvas's own pixels (it is drawn scaled to the page's width)
  const at = (ev) => [ev.offsetX * canvas.width / (canvas.clientWidth || canvas.width),
                      ev.offsetY * canvas.height / (canvas.clientHeight || canvas.height)];
  canvas.addEventListener("pointerdown", (ev) => { if (state.grid) state.down = at(ev); });
  canvas.addEventListener("pointerup", (ev) => {
    if (!state.grid || !state.down) return;
    const up = at(ev);
    const [x, y] = toPlan(...state.down);
    const [x2, y2] = toPlan(...up);
    const dragged = Math.hypot(up[0] - state.down[0], up[1] - state.down[1]) > 8;
    const yaw = dragged ? Math.atan2(y2 - y, x2 - x) : (state.pose ? state.pose.yaw : 0);
    state.down = null;
    hint(x, y, yaw);
  });

  store.on("select", ({ id }) => follow(id));
  store.on("signout", () => follow(null));
  store.on("pose", ({ pose }) => {
    if (!pose || !pose.position) return;
    const yaw = pose.T_world_camera
      ? Math.atan2(pose.T_world_camera[1][2], pose.T_world_camera[0][2])  // the optical axis's heading
      : yawOf(pose.quaternion_wxyz);
    state.pose = { x: pose.position[0], y: pose.position[1], z: pose.position[2], yaw };
    const last = state.traj[state.traj.length - 1];
    if (!last || Math.hypot(last[0] - state.pose.x, last[1] - state.pose.y) > 0.01) state.traj.push([state.pose.x, state.pose.y]);
    draw();
  });
  draw();
  return { refresh, canvas };
}
