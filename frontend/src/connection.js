// The protocol client (docs/protocol.md): one WebSocket, hello/resume, requests matched to
// replies by seq, binary mesh frames decoded, reconnection with back-off, round-trip time.

export const VERSION = 1;

export function readMeshFrame(buffer) {
  const view = new DataView(buffer);
  const n = view.getUint32(0, true);
  const header = JSON.parse(new TextDecoder().decode(new Uint8Array(buffer, 4, n)));
  let at = 4 + n + ((4 - ((4 + n) % 4)) % 4);
  const vertices = new Float32Array(buffer, at, header.vertices * 3);
  at += header.vertices * 12;
  const Index = header.index === "uint16" ? Uint16Array : Uint32Array;
  const faces = new Index(buffer, at, header.faces * 3);
  at += header.faces * 3 * Index.BYTES_PER_ELEMENT;
  at += (4 - (at % 4)) % 4;
  const parts = new Uint8Array(buffer, at, header.faces);
  return { header, vertices, faces, parts };
}

function newSessionId() {
  const bytes = crypto.getRandomValues(new Uint8Array(16));
  return btoa(String.fromCharCode(...bytes)).replace(/\+/g, "-").replace(/\//g, "_").replace(/=+$/, "");
}

export class Connection extends EventTarget {
  constructor(url, session, participant, name) {
    super();
    this.url = url;
    this.session = session || null;
    this.participant = (session && participant) || null;
    this.name = name || null;
    this.seq = 0;
    this.waiting = new Map();
    this.delay = 500;
    this.rtt = null;
    this.open = false;
    this.connect();
    setInterval(() => this.ping(), 2000);
  }

  emit(type, detail) { this.dispatchEvent(new CustomEvent(type, { detail })); }

  connect() {
    this.emit("status", { state: "connecting" });
    // a new session gets its id here, so that the id is in the URL from the first connection:
    // a router keeps every member of a room on the same replica by hashing it
    if (!this.session) { this.session = newSessionId(); this.create = true; this.participant = null; }
    const ws = new WebSocket(`${this.url}?session=${encodeURIComponent(this.session)}`);
    ws.binaryType = "arraybuffer";
    this.ws = ws;
    ws.onopen = async () => {
      try {
        const state = await this.hello();
        this.delay = 500;
        this.open = true;
        this.emit("status", { state: "online" });
        this.emit("state", state);
      } catch (err) {
        if (err.code === "unknown_session" || err.code === "unknown_participant") {     // expired: start afresh
          this.session = this.participant = null;
          this.emit("notice", { message: "The previous session has expired; this is a new one." });
          ws.close();
        } else if (err.code === "elsewhere" || err.code === "unavailable") {
          // the room is live on another server for a while, or the database is away: try
          // again by itself, less and less often (at most every 8 s)
          this.emit("notice", { message: `${err.message} Trying again by itself.`, seconds: 9 });
          ws.close();
        } else this.emit("error", err.frame || { message: String(err) });
      }
    };
    ws.onmessage = (event) => {
      if (event.data instanceof ArrayBuffer) {
        const frame = readMeshFrame(event.data);
        frame.received = performance.now();
        this.emit("mesh", frame);
        return;
      }
      const message = JSON.parse(event.data);
      const pending = message.seq != null ? this.waiting.get(message.seq) : null;
      if (pending) {
        this.waiting.delete(message.seq);
        if (message.op === "error") {
          const err = new Error(message.message);
          err.code = message.code; err.frame = message;
          pending.reject(err);
        } else pending.resolve(message);
        if (message.op === "state") return;
      }
      if (message.op === "error" && !pending) this.emit("error", message);
      else if (!pending || message.op === "state") this.emit(message.op, message);
    };
    ws.onclose = () => {
      const was = this.open;
      this.open = false;
      for (const { reject } of this.waiting.values()) reject(Object.assign(new Error("disconnected"), { code: "disconnected" }));
      this.waiting.clear();
      this.emit("status", { state: "offline", was });
      setTimeout(() => this.connect(), this.delay);
      this.delay = Math.min(this.delay * 2, 8000);
    };
  }

  // join or resume: the same session, as the same participant
  async hello() {
    const fields = { version: VERSION };
    if (this.session) fields.session = this.session;
    if (this.create) fields.create = true;
    if (this.session && this.participant) fields.participant = this.participant;
    if (this.name) fields.name = this.name;
    const state = await this.request("hello", fields);
    this.create = false;
    this.session = state.session;
    this.participant = state.you.id;
    return state;
  }

  send(op, fields = {}) {
    if (!this.ws || this.ws.readyState !== WebSocket.OPEN) return null;
    const seq = ++this.seq;
    this.ws.send(JSON.stringify({ op, seq, ...fields }));
    return seq;
  }

  request(op, fields = {}) {
    return new Promise((resolve, reject) => {
      const seq = this.send(op, fields);
      if (seq === null) { reject(Object.assign(new Error("not connected"), { code: "disconnected" })); return; }
      this.waiting.set(seq, { resolve, reject });
    });
  }

  async ping() {
    if (!this.open) return;
    const t = performance.now();
    try {
      await this.request("ping", { t });
      this.rtt = performance.now() - t;
      this.emit("rtt", { rtt: this.rtt });
    } catch (_) { /* reported by the close handler */ }
  }
}
