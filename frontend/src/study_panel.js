// The participant's side of a study: the tasks one after another (start, finish), then the
// questionnaires (SUS, NASA-TLX, demographics, comments), sent to the server to be scored.

const LIKERT = ["Strongly disagree", "", "", "", "Strongly agree"];
const TLX_LABELS = {
  mental: ["Mental demand", "How mentally demanding was the task?"],
  physical: ["Physical demand", "How physically demanding was the task?"],
  temporal: ["Temporal demand", "How hurried or rushed was the pace of the task?"],
  performance: ["Performance", "How successful were you in accomplishing what you were asked to do? (0 perfect, 100 failure)"],
  effort: ["Effort", "How hard did you have to work to accomplish your level of performance?"],
  frustration: ["Frustration", "How insecure, discouraged, irritated, stressed and annoyed were you?"],
};

function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "class") node.className = v;
    else if (k.startsWith("on")) node.addEventListener(k.slice(2), v);
    else node.setAttribute(k, v);
  }
  for (const c of children) node.append(c);
  return node;
}

async function post(url, body) {
  const r = await fetch(url, { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body) });
  const data = await r.json();
  if (!r.ok) throw Object.assign(new Error(data.error || r.statusText), { status: r.status });
  return data;
}

export async function fetchParticipant(token) {
  const r = await fetch(`/api/participant/${encodeURIComponent(token)}`);
  const data = await r.json();
  if (!r.ok) throw new Error(data.error || "this study link is not valid");
  return data;
}

export class StudyPanel {
  constructor(root, token, info, conn, say) {
    this.root = root; this.token = token; this.info = info; this.conn = conn; this.say = say;
    this.follow();
    root.hidden = false;
    this.render();
  }

  // where the participant is, from the server's record (another browser, a cleared cache or a
  // reload all come back to the same task): the tasks in turn, then the questionnaires
  follow() {
    const { done, running } = this.info.tasks;
    const next = this.tasks.findIndex((t) => (running ? t.id === running : !done.includes(t.id)));
    this.step = next < 0 ? this.tasks.length : next;
    this.running = Boolean(running);
  }

  get tasks() { return this.info.study.tasks; }

  // `news`: what just happened, said aloud (an error if `error`); the focus then moves to the step that follows
  render(news = null, error = false) {
    const tasks = this.tasks;
    this.root.replaceChildren(el("h2", {}, `${this.info.study.name}`), el("p", { class: "muted" }, `Participant ${this.info.label}`));
    if (this.step < tasks.length) this.renderTask(tasks[this.step]);
    else this.renderQuestionnaires();
    if (news === null) return;
    this.say(news, error);
    const step = this.root.querySelector("h3");
    step.tabIndex = -1;
    step.focus();
  }

  // the server's record of the tasks and answers, after it refused a mark or an answer
  // (another tab moved on, say); what the page knew stays if the server cannot be asked
  async reload(message) {
    try { this.info = await fetchParticipant(this.token); } catch (_) { /* keep what we have */ }
    this.follow();
    this.render(message, true);
  }

  // the same, quietly, once the connection is back: the page shows what the server recorded
  // while it was away (a form being filled in stays as it is if nothing changed)
  async sync() {
    const record = (info) => JSON.stringify([[...info.tasks.done].sort(), info.tasks.running, [...info.answered].sort()]);
    const seen = record(this.info);
    try { this.info = await fetchParticipant(this.token); } catch (_) { return; }
    if (record(this.info) === seen) return;
    this.follow();
    this.render();
  }

  renderTask(task) {
    const n = this.tasks.length;
    this.root.append(el("h3", {}, `Task ${this.step + 1} of ${n}: ${task.title}`), el("p", {}, task.instructions || ""));
    if (task.reference) this.root.append(el("img", { class: "reference", src: task.reference, alt: "Reference image of the target shape" }));
    const button = this.running
      ? el("button", { class: "primary", id: "task-finish", onclick: () => this.finish(task) }, "I am done with this task")
      : el("button", { class: "primary", id: "task-start", onclick: () => this.start(task) }, "Start this task");
    this.root.append(button);
    if (this.running) this.root.append(el("p", { class: "muted" }, "The clock is running. Work in the canvas and the 3D view."));
  }

  async start(task) {
    try {
      await this.conn.request("task", { task: task.id, action: "start" });
      this.info.tasks = { ...this.info.tasks, running: task.id };
      this.running = true; this.render(`${task.title}: the clock is running.`);
    } catch (err) { this.reload(err.message); }
  }

  async finish(task) {
    try {
      await this.conn.request("task", { task: task.id, action: "end" });
      this.info.tasks = { done: [...this.info.tasks.done, task.id], running: null };
      this.running = false; this.step += 1; this.render(`${task.title}: done.`);
    } catch (err) { this.reload(err.message); }
  }

  renderQuestionnaires() {
    const asked = this.info.study.questionnaires.filter((q) => !this.info.answered.includes(q));
    if (!asked.length) {
      this.root.append(el("h3", {}, "Thank you!"), el("p", {}, "Your answers are saved. You may close this page."));
      return;
    }
    const kind = asked[0];
    const form = el("form", { id: `q-${kind}`, onsubmit: (e) => { e.preventDefault(); this.submit(kind, form); } });
    if (kind === "sus") {
      form.append(el("h3", {}, "System Usability Scale"), el("p", { class: "muted" }, "1 = strongly disagree, 5 = strongly agree"));
      this.info.sus_items.forEach((item, i) => {
        const row = el("fieldset", { class: "likert" }, el("legend", {}, `${i + 1}. ${item}`));
        for (let v = 1; v <= 5; v++) {
          const name = LIKERT[v - 1] ? `${v}, ${LIKERT[v - 1].toLowerCase()}` : String(v);
          row.append(el("label", { title: LIKERT[v - 1] }, el("input", { type: "radio", name: `sus${i}`, value: v, required: "", "aria-label": name }), ` ${v}`));
        }
        form.append(row);
      });
    } else if (kind === "tlx") {
      form.append(el("h3", {}, "NASA Task Load Index"), el("p", { class: "muted" }, "0 = very low, 100 = very high"));
      for (const scale of this.info.tlx_scales) {
        const [title, question] = TLX_LABELS[scale];
        const out = el("output", { "aria-hidden": "true" }, "50");   // the slider says its value itself
        const input = el("input", { type: "range", min: 0, max: 100, step: 5, value: 50, name: scale, oninput: () => { out.textContent = input.value; } });
        form.append(el("label", { class: "tlx" }, el("strong", {}, title), el("span", { class: "muted" }, question), input, out));
      }
    } else if (kind === "demographics") {
      form.append(el("h3", {}, "About you"),
        el("label", {}, "Age ", el("input", { type: "number", name: "age", min: 10, max: 110 })),
        ...[["modelling", "Experience with 3D modelling "], ["drawing", "Experience with drawing "]].map(([name, text]) =>
          // left at "not said", a scale is recorded as no answer, not as "none"
          el("label", {}, text, el("select", { name }, el("option", { value: "" }, "(not said)"),
            ...this.info.experience.map((o) => el("option", {}, o))))));
    } else {
      form.append(el("h3", {}, "Comments"), el("textarea", { name: "comments", rows: 6, maxlength: 20000, "aria-label": "Comments", placeholder: "Anything you liked, disliked or missed" }));
    }
    // enabled a moment after the form appears: the second click of a double click on the last
    // form's Submit does not send this one untouched
    const submit = el("button", { class: "primary", type: "submit", disabled: "" }, "Submit");
    setTimeout(() => { submit.disabled = false; }, 700);
    form.append(submit);
    this.root.append(form);
  }

  async submit(kind, form) {
    const data = new FormData(form);
    let answer;
    if (kind === "sus") answer = this.info.sus_items.map((_, i) => +data.get(`sus${i}`));
    else if (kind === "tlx") answer = Object.fromEntries(this.info.tlx_scales.map((s) => [s, +data.get(s)]));
    else if (kind === "demographics") answer = { age: data.get("age") ? +data.get("age") : null, modelling: data.get("modelling") || null, drawing: data.get("drawing") || null };
    else answer = String(data.get("comments") || "");
    const button = form.querySelector("button[type=submit]");
    button.disabled = true;   // a double click sends it once
    try {
      await post(`/api/participant/${encodeURIComponent(this.token)}/answers`, { kind, data: answer });
      this.info.answered.push(kind);
      this.render("Your answers are saved.");
    } catch (err) {
      button.disabled = false;
      // answered already (in another tab, say): the server's record says where to go on
      if (err.status === 409) this.reload(err.message); else this.say(err.message, true);
    }
  }
}
