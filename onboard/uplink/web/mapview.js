// The map canvas: the occupancy grid from the robot's tiles, the latest scan, the planned path,
// the pose and its trail, the goal and a tracked target; pan (drag), zoom (wheel, pinch,
// buttons) and a click that names a point in the world frame. World frame: x right, y up on
// the screen; cell [iy][ix] covers x from origin_x + ix*res (protocol §6, row 0 at the bottom).

const TRAIL_POINTS = 3000;
const CLICK_SLOP_PX = 6;

// Cell value -> grey level, as a ROS map_server PGM shows it: free white, occupied black,
// unknown 205, percent in between.
const LUT = new Uint8Array(256);
for (let v = -128; v < 128; v++) {
  let g;
  if (v < 0) g = 205;
  else if (v > 100) g = 0;
  else g = Math.round(254 - v * 2.54);
  LUT[v & 0xff] = g;
}

export class MapView {
  constructor(canvas, { onClick, onCursor }) {
    this.canvas = canvas;
    this.ctx = canvas.getContext("2d");
    this.onClick = onClick;
    this.onCursor = onCursor;
    this.grid = null; // {width, height, res, ox, oy, image: ImageData, canvas: OffscreenCanvas-like}
    this.scan = null;
    this.path = null;
    this.pose = null;
    this.trail = [];
    this.goal = null;
    this.pendingGoal = null;
    this.target = null;
    this.view = { cx: 0, cy: 0, scale: 60 }; // px per metre (CSS px)
    this.autoFit = true;
    this.follow = false;
    this.dirty = true;
    this.pointers = new Map();
    this.drag = null;
    this._bind();
    new ResizeObserver(() => this._resize()).observe(canvas);
    this._resize();
    const frame = () => {
      if (this.dirty) this._draw();
      requestAnimationFrame(frame);
    };
    requestAnimationFrame(frame);
  }

  // ------------------------------------------------------------------ data in
  applyMap(msg, tiles) {
    // Tiles sit on a lattice fixed in the world (protocol §6): (ox, oy) is the grid's cell
    // [0][0] on it. A diff with a larger grid grows the one held; its cells stay in place.
    const res = msg.resolution_m;
    const ox = Math.round((msg.origin_x_m - msg.tile_origin_x_m) / res);
    const oy = Math.round((msg.origin_y_m - msg.tile_origin_y_m) / res);
    let g = this.grid;
    const lattice =
      g && g.res === res && g.tileSize === msg.tile_size_cells &&
      g.tox === msg.tile_origin_x_m && g.toy === msg.tile_origin_y_m;
    const same = lattice && g.width === msg.width && g.height === msg.height && g.latX === ox && g.latY === oy;
    if (msg.full || !same) {
      const canvas = document.createElement("canvas");
      canvas.width = msg.width;
      canvas.height = msg.height;
      const c = canvas.getContext("2d");
      const image = c.createImageData(msg.width, msg.height);
      image.data.fill(205);
      for (let i = 3; i < image.data.length; i += 4) image.data[i] = 255;
      if (!msg.full && lattice) {
        // grown: copy the rows held to where they now lie (canvas row 0 is the top)
        const dx = g.latX - ox, dy = g.latY - oy;
        for (let r = 0; r < g.height; r++) {
          const src = (g.height - 1 - r) * g.width * 4;
          const py = msg.height - 1 - (r + dy);
          if (py < 0 || py >= msg.height || dx < 0 || dx + g.width > msg.width) continue;
          image.data.set(g.image.data.subarray(src, src + g.width * 4), (py * msg.width + dx) * 4);
        }
        c.putImageData(image, 0, 0);
      }
      g = {
        width: msg.width, height: msg.height, res, ox: msg.origin_x_m, oy: msg.origin_y_m,
        latX: ox, latY: oy, tileSize: msg.tile_size_cells, tox: msg.tile_origin_x_m,
        toy: msg.tile_origin_y_m, image, canvas, c, version: msg.version, known: null,
      };
      this.grid = g;
    }
    g.version = msg.version;
    const data = g.image.data;
    let x0 = Infinity, y0 = Infinity, x1 = -1, y1 = -1;
    for (const t of tiles) {
      // the tile's cell [0][0] in the grid; cut to the grid's edges
      const ix0 = t.tx * t.w - g.latX, iy0 = t.ty * t.h - g.latY;
      const c0 = Math.max(0, ix0), c1 = Math.min(g.width, ix0 + t.w);
      const r0 = Math.max(0, iy0), r1 = Math.min(g.height, iy0 + t.h);
      if (c0 >= c1 || r0 >= r1) continue;
      for (let iy = r0; iy < r1; iy++) {
        const py = g.height - 1 - iy; // canvas row 0 is the top: the highest y
        let o = (py * g.width + c0) * 4;
        const row = (iy - iy0) * t.w - ix0;
        for (let ix = c0; ix < c1; ix++, o += 4) {
          const v = LUT[t.cells[row + ix] & 0xff];
          data[o] = v;
          data[o + 1] = v;
          data[o + 2] = v;
        }
      }
      x0 = Math.min(x0, c0);
      x1 = Math.max(x1, c1);
      y0 = Math.min(y0, g.height - r1);
      y1 = Math.max(y1, g.height - r0);
    }
    if (x1 >= 0) g.c.putImageData(g.image, 0, 0, x0, y0, x1 - x0, y1 - y0);
    if (this.autoFit) this.fit();
    this.dirty = true;
  }

  /** A new session: the robot sends its current path again (if it has one). */
  newSession() {
    this.path = null;
    this.scan = null;
    this.pendingGoal = null;
    this.dirty = true;
  }

  clearTrail() { this.trail = []; this.dirty = true; }

  setScan(scan) { this.scan = scan; this.dirty = true; }
  setPath(path) { this.path = path.curve.length || path.waypoints.length ? path : null; this.dirty = true; }
  setGoal(goal) { this.goal = goal; if (goal) this.pendingGoal = null; this.dirty = true; }
  setPendingGoal(goal) { this.pendingGoal = goal; this.dirty = true; }
  setTarget(target) { this.target = target; this.dirty = true; }

  setPose(pose) {
    this.pose = pose;
    const last = this.trail[this.trail.length - 1];
    if (!last || Math.hypot(pose.x_m - last[0], pose.y_m - last[1]) > 0.01) {
      this.trail.push([pose.x_m, pose.y_m]);
      if (this.trail.length > TRAIL_POINTS) this.trail.splice(0, this.trail.length - TRAIL_POINTS);
    }
    if (this.follow) { this.view.cx = pose.x_m; this.view.cy = pose.y_m; }
    this.dirty = true;
  }

  // ------------------------------------------------------------------ view
  worldToScreen(x, y) {
    const v = this.view;
    return [this.w / 2 + (x - v.cx) * v.scale, this.h / 2 - (y - v.cy) * v.scale];
  }

  screenToWorld(px, py) {
    const v = this.view;
    return [v.cx + (px - this.w / 2) / v.scale, v.cy - (py - this.h / 2) / v.scale];
  }

  /** Fit the known part of the map (or the whole grid if nothing is known yet). */
  fit() {
    const g = this.grid;
    if (!g) return;
    const box = this._knownBox(g);
    const [x0, y0, x1, y1] = box || [g.ox, g.oy, g.ox + g.width * g.res, g.oy + g.height * g.res];
    const margin = 0.5;
    const wm = x1 - x0 + 2 * margin, hm = y1 - y0 + 2 * margin;
    this.view.cx = (x0 + x1) / 2;
    this.view.cy = (y0 + y1) / 2;
    this.view.scale = Math.max(2, Math.min(this.w / wm, this.h / hm));
    this.dirty = true;
  }

  zoom(factor, px = this.w / 2, py = this.h / 2) {
    const [wx, wy] = this.screenToWorld(px, py);
    this.view.scale = Math.min(2000, Math.max(1, this.view.scale * factor));
    const [nx, ny] = this.screenToWorld(px, py);
    this.view.cx += wx - nx;
    this.view.cy += wy - ny;
    this.autoFit = false;
    this.dirty = true;
  }

  _knownBox(g) {
    const d = g.image.data;
    let x0 = Infinity, x1 = -1, y0 = Infinity, y1 = -1;
    for (let py = 0; py < g.height; py++) {
      let o = py * g.width * 4;
      for (let px = 0; px < g.width; px++, o += 4) {
        if (d[o] !== 205) {
          if (px < x0) x0 = px;
          if (px > x1) x1 = px;
          if (py < y0) y0 = py;
          if (py > y1) y1 = py;
        }
      }
    }
    if (x1 < 0) return null;
    // canvas rows to world y: row py covers iy = height - 1 - py
    return [g.ox + x0 * g.res, g.oy + (g.height - 1 - y1) * g.res, g.ox + (x1 + 1) * g.res, g.oy + (g.height - y0) * g.res];
  }

  _resize() {
    const r = this.canvas.getBoundingClientRect();
    const dpr = window.devicePixelRatio || 1;
    this.w = Math.max(1, r.width);
    this.h = Math.max(1, r.height);
    this.dpr = dpr;
    this.canvas.width = Math.round(this.w * dpr);
    this.canvas.height = Math.round(this.h * dpr);
    if (this.autoFit) this.fit();
    this.dirty = true;
  }

  // ------------------------------------------------------------------ input
  _bind() {
    const c = this.canvas;
    c.addEventListener("pointerdown", (e) => {
      c.setPointerCapture(e.pointerId);
      this.pointers.set(e.pointerId, [e.offsetX, e.offsetY]);
      if (this.pointers.size === 1) {
        this.drag = { x: e.offsetX, y: e.offsetY, cx: this.view.cx, cy: this.view.cy, moved: false };
      } else {
        this.drag = null;
        this.pinch = this._pinchState();
      }
    });
    c.addEventListener("pointermove", (e) => {
      const [wx, wy] = this.screenToWorld(e.offsetX, e.offsetY);
      this.onCursor(wx, wy);
      if (!this.pointers.has(e.pointerId)) return;
      this.pointers.set(e.pointerId, [e.offsetX, e.offsetY]);
      if (this.pointers.size >= 2 && this.pinch) {
        const now = this._pinchState();
        this.zoom(now.d / this.pinch.d, now.x, now.y);
        this.pinch = now;
        return;
      }
      const d = this.drag;
      if (!d) return;
      const dx = e.offsetX - d.x, dy = e.offsetY - d.y;
      if (!d.moved && Math.hypot(dx, dy) < CLICK_SLOP_PX) return;
      d.moved = true;
      this.autoFit = false;
      this.follow = false;
      this.view.cx = d.cx - dx / this.view.scale;
      this.view.cy = d.cy + dy / this.view.scale;
      this.dirty = true;
    });
    const end = (e) => {
      const d = this.drag;
      const wasPinch = this.pointers.size >= 2;
      this.pointers.delete(e.pointerId);
      if (this.pointers.size < 2) this.pinch = null;
      if (e.type === "pointerup" && d && !d.moved && !wasPinch && this.pointers.size === 0) {
        const [wx, wy] = this.screenToWorld(e.offsetX, e.offsetY);
        this.onClick(wx, wy);
      }
      if (this.pointers.size === 0) this.drag = null;
    };
    c.addEventListener("pointerup", end);
    c.addEventListener("pointercancel", end);
    c.addEventListener("wheel", (e) => {
      e.preventDefault();
      this.zoom(Math.exp(-e.deltaY * 0.0015), e.offsetX, e.offsetY);
    }, { passive: false });
  }

  _pinchState() {
    const [a, b] = [...this.pointers.values()];
    return { d: Math.max(1, Math.hypot(a[0] - b[0], a[1] - b[1])), x: (a[0] + b[0]) / 2, y: (a[1] + b[1]) / 2 };
  }

  // ------------------------------------------------------------------ drawing
  _draw() {
    this.dirty = false;
    const ctx = this.ctx;
    ctx.setTransform(this.dpr, 0, 0, this.dpr, 0, 0);
    ctx.fillStyle = "#0e1013";
    ctx.fillRect(0, 0, this.w, this.h);
    const g = this.grid;
    if (g) {
      const [sx, sy] = this.worldToScreen(g.ox, g.oy + g.height * g.res);
      const k = this.view.scale * g.res;
      ctx.imageSmoothingEnabled = false;
      ctx.drawImage(g.canvas, sx, sy, g.width * k, g.height * k);
    }
    this._drawScale(ctx);
    this._drawPath(ctx);
    this._drawTrail(ctx);
    this._drawScan(ctx);
    this._drawMarker(ctx, this.pendingGoal, "#d29922", true);
    this._drawMarker(ctx, this.goal, "#1f6feb", false);
    this._drawTarget(ctx);
    this._drawRobot(ctx);
  }

  _line(ctx, points, color, width) {
    if (!points || points.length < 2) return;
    ctx.beginPath();
    let [x, y] = this.worldToScreen(points[0][0], points[0][1]);
    ctx.moveTo(x, y);
    for (let i = 1; i < points.length; i++) {
      [x, y] = this.worldToScreen(points[i][0], points[i][1]);
      ctx.lineTo(x, y);
    }
    ctx.strokeStyle = color;
    ctx.lineWidth = width;
    ctx.lineJoin = "round";
    ctx.stroke();
  }

  _drawTrail(ctx) { this._line(ctx, this.trail, "rgba(35, 134, 54, 0.95)", 2.5); }

  _drawPath(ctx) {
    const p = this.path;
    if (!p) return;
    this._line(ctx, p.curve.length ? p.curve : p.waypoints, "#1f6feb", 3);
    ctx.fillStyle = "#1f6feb";
    for (const w of p.waypoints) {
      const [x, y] = this.worldToScreen(w[0], w[1]);
      ctx.fillRect(x - 2.5, y - 2.5, 5, 5);
    }
  }

  _drawScan(ctx) {
    const s = this.scan;
    if (!s) return;
    const { x_m: px, y_m: py, yaw_rad: yaw } = s.pose;
    ctx.fillStyle = "#ff3b30";
    const r = Math.max(2, Math.min(4, this.view.scale * 0.03));
    for (let i = 0; i < s.angles_rad.length; i++) {
      const range = s.ranges_m[i];
      if (range === null) continue;
      const a = yaw + s.angles_rad[i];
      const [x, y] = this.worldToScreen(px + range * Math.cos(a), py + range * Math.sin(a));
      ctx.fillRect(x - r / 2, y - r / 2, r, r);
    }
  }

  _drawMarker(ctx, p, color, dashed) {
    if (!p) return;
    const [x, y] = this.worldToScreen(p[0], p[1]);
    ctx.save();
    ctx.strokeStyle = color;
    ctx.lineWidth = 3;
    if (dashed) ctx.setLineDash([4, 3]);
    ctx.beginPath();
    ctx.arc(x, y, 10, 0, 2 * Math.PI);
    ctx.moveTo(x - 15, y); ctx.lineTo(x + 15, y);
    ctx.moveTo(x, y - 15); ctx.lineTo(x, y + 15);
    ctx.stroke();
    ctx.restore();
  }

  _drawTarget(ctx) {
    if (!this.target) return;
    const [x, y] = this.worldToScreen(this.target[0], this.target[1]);
    ctx.fillStyle = "rgba(255, 0, 200, 0.8)";
    ctx.beginPath();
    ctx.arc(x, y, Math.max(5, this.view.scale * 0.1), 0, 2 * Math.PI);
    ctx.fill();
  }

  _drawRobot(ctx) {
    const p = this.pose;
    if (!p) return;
    const [x, y] = this.worldToScreen(p.x_m, p.y_m);
    const size = Math.max(9, this.view.scale * 0.12);
    ctx.save();
    ctx.translate(x, y);
    ctx.rotate(-p.yaw_rad);
    ctx.beginPath();
    ctx.moveTo(size * 1.4, 0);
    ctx.lineTo(-size, size * 0.8);
    ctx.lineTo(-size * 0.5, 0);
    ctx.lineTo(-size, -size * 0.8);
    ctx.closePath();
    ctx.fillStyle = "#2ea043";
    ctx.strokeStyle = "#fff";
    ctx.lineWidth = 1.5;
    ctx.fill();
    ctx.stroke();
    ctx.restore();
  }

  _drawScale(ctx) {
    // a scale bar of 1, 2 or 5 × 10^n metres, about 100 px long
    const target = 100 / this.view.scale;
    const p = Math.pow(10, Math.floor(Math.log10(target)));
    const m = [1, 2, 5, 10].map((k) => k * p).find((v) => v >= target * 0.6) || p;
    const len = m * this.view.scale;
    const x = 16, y = this.h - 34;
    ctx.fillStyle = "rgba(14, 16, 19, 0.7)";
    ctx.fillRect(x - 6, y - 18, len + 12, 24);
    ctx.strokeStyle = "#e8eaed";
    ctx.lineWidth = 2;
    ctx.beginPath();
    ctx.moveTo(x, y - 4); ctx.lineTo(x, y); ctx.lineTo(x + len, y); ctx.lineTo(x + len, y - 4);
    ctx.stroke();
    ctx.fillStyle = "#e8eaed";
    ctx.font = "12px system-ui, sans-serif";
    ctx.fillText(m >= 1 ? `${m} m` : `${Math.round(m * 100)} cm`, x, y - 6);
  }
}
