// The uplink client (docs/protocol-uplink.md): hello, commands with one reply each, telemetry,
// map tiles, a ping every 2 s (the operator must keep talking, and a silent link is a dead
// one), and reconnection with back-off. It knows nothing of the page.

export const PROTOCOL = 2;
const PING_EVERY_MS = 2000;
const SILENT_MS = 6000; // no message for this long: the link is down (status comes at 2 Hz)
const REPLY_TIMEOUT_MS = 10000;
const BACKOFF_MS = [500, 1000, 2000, 3000, 5000];

// Close codes after which retrying with the same hello cannot help.
const FINAL = new Map([
  [4002, "the robot refused the hello"],
  [4003, "wrong token"],
  [4004, "the robot speaks another protocol version"],
]);

export class CommandError extends Error {
  constructor(reply) {
    super(reply.message);
    this.code = reply.code;
    this.field = reply.field;
  }
}

const MAGIC = [0x53, 0x4e, 0x4b, 0x4d]; // "SNKM"

/** One binary map frame (protocol §6): the 24-byte header and the int8 cells, or null. */
export function parseTile(buffer) {
  if (buffer.byteLength < 24) return null;
  const v = new DataView(buffer);
  for (let i = 0; i < 4; i++) if (v.getUint8(i) !== MAGIC[i]) return null;
  if (v.getUint8(4) !== 2) return null;
  const tile = {
    version: v.getUint32(8, true),
    tx: v.getInt32(12, true),
    ty: v.getInt32(16, true),
    w: v.getUint16(20, true),
    h: v.getUint16(22, true),
  };
  if (tile.w !== tile.h || buffer.byteLength !== 24 + tile.w * tile.h) return null;
  tile.cells = new Int8Array(buffer, 24, tile.w * tile.h);
  return tile;
}

/**
 * The robot link. Callbacks: onState(state, detail) with state "connecting" | "up" | "down";
 * onWelcome(welcome); onMessage(msg) for telemetry; onTiles(mapMessage, tiles) once a map
 * message's tiles have all arrived; onRefused(text, final) when the robot ends the session.
 */
export class RobotLink {
  constructor(url, callbacks) {
    this.url = url;
    this.cb = callbacks;
    this.ws = null;
    this.hello = null;
    this.nextId = 1;
    this.pending = new Map();
    this.attempt = 0;
    this.welcome = null;
    this.lastRx = 0;
    this.timers = [];
    this.wanted = false;
    this.bytesIn = 0; // WebSocket payload received (bytes; text counted in UTF-16 units)
    this.messagesIn = 0;
    this.mapMsg = null;
    this.mapTiles = [];
  }

  /** Start (or restart) a session with this hello; reconnects until stop(). */
  start(token, role, name) {
    this.hello = { type: "hello", protocol: PROTOCOL, token, role, client_name: name || "dashboard" };
    this.wanted = true;
    this.attempt = 0;
    this._closeSocket();
    this._open();
  }

  stop() {
    this.wanted = false;
    this._closeSocket();
    this.cb.onState("down", "logged out");
  }

  get up() {
    return this.welcome !== null && this.ws !== null && this.ws.readyState === WebSocket.OPEN;
  }

  /** Send a command; resolves with the ack's result, rejects with CommandError. */
  command(type, fields = {}) {
    if (!this.up) return Promise.reject(new CommandError({ code: "link_down", message: "the link is down: not sent" }));
    const id = this.nextId++;
    const msg = { type, id, ...fields };
    return new Promise((resolve, reject) => {
      const timer = setTimeout(() => {
        this.pending.delete(id);
        reject(new CommandError({ code: "timeout", message: `${type}: no reply` }));
      }, REPLY_TIMEOUT_MS);
      this.pending.set(id, { resolve, reject, timer });
      this.ws.send(JSON.stringify(msg));
    });
  }

  _open() {
    this.cb.onState("connecting", this.attempt ? `retry ${this.attempt}` : "");
    let ws;
    try {
      ws = new WebSocket(this.url);
    } catch (err) {
      this._retry(String(err));
      return;
    }
    ws.binaryType = "arraybuffer";
    this.ws = ws;
    this.welcome = null;
    ws.onopen = () => {
      this.lastRx = performance.now();
      ws.send(JSON.stringify(this.hello));
    };
    ws.onmessage = (ev) => this._receive(ws, ev.data);
    ws.onclose = (ev) => this._closed(ws, ev);
    ws.onerror = () => {}; // onclose follows with the code
  }

  _receive(ws, data) {
    if (ws !== this.ws) return;
    this.lastRx = performance.now();
    this.messagesIn += 1;
    if (data instanceof ArrayBuffer) {
      this.bytesIn += data.byteLength;
      this._tile(data);
      return;
    }
    this.bytesIn += data.length;
    let msg;
    try {
      msg = JSON.parse(data);
    } catch {
      return; // the robot sends JSON only; a broken frame is dropped
    }
    if (this.welcome === null) {
      if (msg.type === "welcome") {
        this.welcome = msg;
        this.attempt = 0;
        this._startTimers(ws);
        this.cb.onWelcome(msg);
        this.cb.onState("up", "");
      } else if (msg.type === "error") {
        this.refusal = msg;
      }
      return;
    }
    if (msg.type === "ack" || msg.type === "error") {
      const p = msg.id === null || msg.id === undefined ? null : this.pending.get(msg.id);
      if (p) {
        this.pending.delete(msg.id);
        clearTimeout(p.timer);
        if (msg.type === "ack") p.resolve(msg.result);
        else p.reject(new CommandError(msg));
      }
      return;
    }
    if (msg.type === "map") {
      this.mapMsg = msg;
      this.mapTiles = [];
      if (msg.tiles.length === 0) this.cb.onTiles(msg, []);
      return;
    }
    this.cb.onMessage(msg);
  }

  _tile(buffer) {
    const m = this.mapMsg;
    const tile = parseTile(buffer);
    if (!m || !tile || tile.version > m.version) return; // not announced: dropped (§6)
    const key = m.tiles[this.mapTiles.length];
    if (!key || key[0] !== tile.tx || key[1] !== tile.ty) return;
    this.mapTiles.push(tile);
    if (this.mapTiles.length === m.tiles.length) {
      this.cb.onTiles(m, this.mapTiles);
      this.mapMsg = null;
      this.mapTiles = [];
    }
  }

  _startTimers(ws) {
    this._clearTimers();
    this.timers.push(
      setInterval(() => {
        if (ws !== this.ws) return;
        if (performance.now() - this.lastRx > SILENT_MS) {
          this.cb.onState("down", "no data from the robot");
          ws.close();
          this._closed(ws, { code: 1006, reason: "silent" });
          return;
        }
        this.command("ping").catch(() => {});
      }, PING_EVERY_MS),
    );
  }

  _clearTimers() {
    for (const t of this.timers) clearInterval(t);
    this.timers = [];
  }

  _failPending(text) {
    for (const [, p] of this.pending) {
      clearTimeout(p.timer);
      p.reject(new CommandError({ code: "link_down", message: text }));
    }
    this.pending.clear();
  }

  _closed(ws, ev) {
    if (ws !== this.ws) return;
    this.ws = null;
    this.welcome = null;
    this.mapMsg = null;
    this._clearTimers();
    this._failPending("the link went down before the reply");
    if (!this.wanted) return;
    const refusal = this.refusal;
    this.refusal = null;
    if (FINAL.has(ev.code)) {
      this.wanted = false;
      this.cb.onState("down", FINAL.get(ev.code));
      this.cb.onRefused(refusal ? refusal.message : FINAL.get(ev.code), true, ev.code);
      return;
    }
    if (ev.code === 4005) {
      // someone else holds control: stay connected as an observer
      this.hello = { ...this.hello, role: "observer" };
      this.cb.onRefused(refusal ? refusal.message : "another client holds control", false, ev.code);
      this.attempt = 0;
      this._open();
      return;
    }
    this._retry(ev.code === 1001 ? "the robot's service is restarting" : "link lost");
  }

  _retry(detail) {
    this.cb.onState("down", detail);
    const wait = BACKOFF_MS[Math.min(this.attempt, BACKOFF_MS.length - 1)];
    this.attempt += 1;
    setTimeout(() => {
      if (this.wanted && this.ws === null) this._open();
    }, wait);
  }

  _closeSocket() {
    const ws = this.ws;
    this.ws = null;
    this.welcome = null;
    this._clearTimers();
    this._failPending("closed");
    if (ws) ws.close(1000, "bye");
  }
}
