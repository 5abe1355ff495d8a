// hirlbench teach pilot: a simulated participant inside the real page (evaluated by pilot.py).
// It reacts to what the page shows: each `teach:shown` frame whose move it decides to judge gets a
// key press after a reaction delay drawn from the persona model (log-normal around the person's
// median, shorter with practice, varying press to press), as a keydown event the page handles
// like a real one. Every press is logged with the move it judged; `teach:judged` says where the
// page credited it.
(params) => {
  "use strict";
  let seed = params.seed >>> 0;
  const rand = () => {  // mulberry32: a small seeded PRNG (the pilot's own draws)
    seed = (seed + 0x6D2B79F5) >>> 0;
    let t = seed;
    t = Math.imul(t ^ (t >>> 15), t | 1);
    t ^= t + Math.imul(t ^ (t >>> 7), t | 61);
    return ((t ^ (t >>> 14)) >>> 0) / 4294967296;
  };
  const normal = () => Math.sqrt(-2 * Math.log(1 - rand())) * Math.cos(2 * Math.PI * rand());
  const P = { log: [], shown: [], practice: [], busy: false, lastDist: null };
  window.__pilot = P;
  // persona.py PersonaTeacher._delay: median * exp(-DELAY_PRACTICE * (t / T - 0.25)) * exp(N(0, sd))
  const delay = (tSession) => params.median_s * Math.exp(-params.practice * (tSession / params.time_limit - 0.25)) *
    Math.exp(params.log_sd * normal());
  const press = (key) => document.dispatchEvent(new KeyboardEvent("keydown", { key, bubbles: true }));

  document.addEventListener("teach:shown", (ev) => {
    const { version, at, frame, phase } = ev.detail;
    P.shown.push({ version, at });
    if (phase === "practice") {
      if (!frame.move || frame.move.session_step === null) return;
      const d = delay(0);
      P.practice.push(d);
      setTimeout(() => press(" "), d * 1000);
      return;
    }
    if (phase !== "running" || frame.mode !== "watch") return;
    const judgeable = frame.credit === "past" ? (frame.move && frame.move.session_step !== null && frame.move.label === "none")
      : true;
    const dist = frame.distance_to_goal;
    const improved = P.lastDist === null ? true : dist < P.lastDist;
    P.lastDist = dist;
    if (!judgeable || P.busy || frame.feedback_left <= 0 || rand() >= params.p_judge) return;
    const d = delay(frame.t_session);
    P.busy = true;
    const entry = { judged: version, shown_at: at, delay: d, value: improved ? 1 : -1 };
    P.log.push(entry);
    setTimeout(() => {
      P.pending = entry;
      press(entry.value > 0 ? "g" : "b");
      P.busy = false;
    }, d * 1000);
  });
  document.addEventListener("teach:judged", (ev) => {
    const e = P.pending;
    if (!e) return;
    P.pending = null;
    Object.assign(e, { pressed_at: ev.detail.pressed, credited: ev.detail.frame, error: ev.detail.error,
                       confirmed_at: ev.detail.confirmed });
  });
  return true;
}
