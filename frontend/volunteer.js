// The volunteer's page: consent, then questions pushed over a WebSocket, answered here.
// Everything shown that came from agents or the server is set with textContent, never as HTML.
import { element, find, request, showOnly } from "./common.js";
import { questionArrived, questionGone, setUpAlerts } from "./volunteer_alerts.js";
import { showFacts } from "./volunteer_facts.js";

const SESSION_KEY = "askloop.volunteer.session";
const INVITE_KEY = "askloop.volunteer.invite";
const EXTERNAL_KEY = "askloop.volunteer.external-ids";
const DRAFTS_KEY = "askloop.volunteer.drafts";
const WARN_S = 10; // the lease's last seconds, shown as a warning
// a participant pool's ids of the volunteer, which it adds to the invitation link (Prolific's three, or a generic one)
const EXTERNAL_ID_NAMES = ["PROLIFIC_PID", "STUDY_ID", "SESSION_ID", "external_id"];
const query = new URLSearchParams(location.search);
const invite = query.get("invite");
if (invite) {
  sessionStorage.setItem(INVITE_KEY, invite);
  const ids = Object.fromEntries(EXTERNAL_ID_NAMES.filter((name) => query.get(name)).map((name) => [name, query.get(name)]));
  sessionStorage.setItem(EXTERNAL_KEY, JSON.stringify(ids));
}
let consentVersion = null;
let socket = null;
let current = null; // the question (or open-world step) on screen: {question_id, kind, ...}
let holding = null; // the open episode this volunteer carries out: {episode_id, task}
let finished = null; // once the volunteer's part is over, the section the page stays on
let practice = null; // the next question is a practice one: {number, of}
let retryMs = 500;
let reconnectS = 0; // how long a held question or episode waits for this volunteer once the connection is lost
let leaseEnds = null; // when the lease of the question on screen ends, on this page's monotonic clock (ms)
let shownAt = 0; // when it was shown (ms, monotonic): the time an answer took
let lostAt = null; // when the connection was lost (ms, monotonic), while it is
let queueTimer = null; // while connected: asks for the waiting screen's figures again, every queue_refresh_s
let figuresAt = 0; // when the waiting screen's figures last came (ms, monotonic)
const skipped = new Map(); // question id to the episode of the question this volunteer skipped: one coming back is said to
const sent = new Map(); // question id to the answer last sent, until the server says it is stored

function show(section) {
  const shown = finished ?? section;
  const wasWaiting = !find("#waiting").hidden;
  showOnly(["#join", "#waiting", "#question", "#step", "#finished", "#screened-out"], shown);
  find("#holding").hidden = !holding || shown === "#join" || Boolean(finished);
  find("#history").hidden = !find("#history-list").children.length || shown === "#join";
  if (shown !== "#question" && shown !== "#step") {
    leaseEnds = null;
    questionGone();
  }
  // back to waiting with figures from before (not the welcome's): asked again, unless a question comes first (one
  // often follows an answer)
  if (shown === "#waiting" && !wasWaiting && performance.now() - figuresAt > 1000) setTimeout(askQueue, 1000);
}

function askQueue() {
  if (socket && socket.readyState === WebSocket.OPEN && !find("#waiting").hidden) socket.send(JSON.stringify({ type: "queue" }));
}

// What the volunteer typed, by question id with the question's episode, kept in this tab until it is sent: a question
// that lapsed and comes back to them comes back with it. A question is known by both: a screening question's id may
// be a real question's too.
function drafts() {
  return JSON.parse(sessionStorage.getItem(DRAFTS_KEY) || "{}");
}

function keepDraft(offered, text) {
  if (!text) return dropDraft(offered.question_id);
  sessionStorage.setItem(DRAFTS_KEY, JSON.stringify({ ...drafts(), [offered.question_id]: { episode_id: offered.episode_id, text } }));
}

function dropDraft(questionId) {
  const kept = drafts();
  delete kept[questionId];
  sessionStorage.setItem(DRAFTS_KEY, JSON.stringify(kept));
}

function draftOf(offered) {
  const kept = drafts()[offered.question_id];
  return kept && kept.episode_id === offered.episode_id ? kept.text : "";
}

// The question on screen, by the id of a message about it (a reply, a withdrawal), or as offered again.
const isShown = (questionId) => current !== null && current.question_id === questionId;
const isShownAgain = (offered) => isShown(offered.question_id) && current.episode_id === offered.episode_id;

const secondsText = (seconds) => `${seconds} s`;

// The lease's countdown (or, for an open episode's step, how long it stays theirs), and the hold's while away.
function tick() {
  const now = performance.now();
  const away = lostAt === null ? null : Math.max(0, Math.ceil(reconnectS - (now - lostAt) / 1000));
  const holdingTime = find("#holding-time");
  holdingTime.textContent = away === null
    ? `This episode stays yours while this page is open (if the connection is lost, for ${secondsText(reconnectS)} more).`
    : `Connection lost: this episode stays yours for ${secondsText(away)} if the page reconnects.`;
  holdingTime.classList.toggle("warning", away !== null);
  if (!current) return;
  const lease = find(current.kind === "question" ? "#lease" : "#step-lease");
  lease.classList.remove("warning");
  if (practice !== null || current.practice) {
    lease.textContent = "";
  } else if (current.open_world && current.kind !== "look") {
    lease.textContent = "This is yours to do while this page is open; take the time it needs.";
  } else if (leaseEnds !== null) {
    const left = Math.max(0, Math.ceil((leaseEnds - now) / 1000));
    lease.classList.toggle("warning", left <= WARN_S);
    lease.textContent = left === 0
      ? "Time is up: this goes to another volunteer (what you typed is kept, in case it comes back to you)."
      : left <= WARN_S
        ? `Only ${secondsText(left)} left to answer, then it goes to another volunteer.`
        : `Time left to answer: ${secondsText(left)}.`;
  }
}

function withdrawnNote(reason) {
  return {
    time_up: "Your time for that question ran out, so it went to another volunteer. What you typed is kept, in case it comes back to you.",
    away: "You were away too long, so that question went to another volunteer.",
    model: "That question was answered by the study's model: nobody answered it within the time its episode allows.",
    not_yours: "That question is no longer yours: it was answered, or went to another volunteer, while you were away.",
    revoked: "Your invitation was withdrawn, so that question went back.",
    cancelled: "The run that question came from was stopped; the next question will come here.",
  }[reason] ?? "That question is no longer yours; the next one will come here.";
}

function showQueue(waiting, averageS) {
  figuresAt = performance.now();
  const questions = waiting === 1 ? "1 question is" : `${waiting} questions are`;
  const average = averageS === null ? "" : ` An answer takes ${Math.round(averageS)} s on average.`;
  find("#queue").textContent = `${questions} waiting in the study now (other volunteers may be answering them).${average}`;
}

function remember(questionId, late) {
  const text = sent.get(questionId);
  sent.delete(questionId);
  dropDraft(questionId);
  if (!isShown(questionId) || text === undefined) return;
  const asked = current.kind === "question" ? current.question.replace(/^\s*ask:\s*/i, "") : current.question || "Look around";
  const seconds = Math.round((performance.now() - shownAt) / 1000);
  const item = element("li");
  item.append(
    element("span", "history-asked", asked),
    element("span", "history-answer", text),
    element("span", "history-time", late ? `${secondsText(seconds)}, too late to be used` : `took ${secondsText(seconds)}`),
  );
  find("#history-list").prepend(item);
}

function webAddress(url) {
  try {
    return ["http:", "https:"].includes(new URL(url).protocol) ? url : null;
  } catch {
    return null;
  }
}

// The volunteer's part is over: the section says why, with a link to the participant pool's page if there is one.
function endWith(section, text, linkSelector, url) {
  finished = section;
  current = null;
  practice = null;
  find(`${section}-text`).textContent = text;
  const link = find(linkSelector);
  const address = url && webAddress(url);
  link.hidden = !address;
  if (address) link.href = address;
  else link.removeAttribute("href");
  status("");
  show(section);
}

function finishStudy(message) {
  const text = message.reason === "quota"
    ? "You have answered all the questions this study asks of you."
    : "This study has ended: there are no more questions for you.";
  endWith("#finished", text, "#finish-link", message.completion_url);
}

// The practice round is over and not passed: thanks, the study's link if it has one, and no more questions.
function screenedOut(message) {
  const text = `You answered ${message.right} of ${message.of} practice questions as expected, ` +
    "which is not enough for this study, so no more questions will come to you. Thank you for your time.";
  endWith("#screened-out", text, "#screened-out-link", message.url);
}

function hold(episode) {
  holding = episode;
  if (episode) find("#holding-task").textContent = episode.task;
  find("#holding").hidden = !holding;
}

function status(text) {
  find("#status").textContent = text;
}

async function loadConsent() {
  const consent = (await request("/api/volunteers/consent")).data;
  consentVersion = consent.version;
  find("#consent-text").textContent = consent.text;
}

async function join(event) {
  event.preventDefault();
  const body = { consent: find("#agree").checked, consent_version: consentVersion };
  const name = find("#display-name").value.trim();
  if (name) body.display_name = name;
  const code = sessionStorage.getItem(INVITE_KEY);
  if (code) body.invite = code;
  const externalIds = JSON.parse(sessionStorage.getItem(EXTERNAL_KEY) || "{}");
  if (Object.keys(externalIds).length) body.external_ids = externalIds;
  const joined = await request("/api/volunteers", { method: "POST", body });
  if (!joined.ok) {
    status(joined.error);
    return;
  }
  localStorage.setItem(SESSION_KEY, joined.data.session);
  connect();
}

function connect() {
  const session = localStorage.getItem(SESSION_KEY);
  if (!session) {
    if (!sessionStorage.getItem(INVITE_KEY)) status("You need an invitation link to take part: ask the study's researcher for one.");
    show("#join");
    return;
  }
  const scheme = location.protocol === "https:" ? "wss:" : "ws:";
  socket = new WebSocket(`${scheme}//${location.host}/api/volunteers/socket`);
  socket.onopen = () => {
    retryMs = 500;
    // the question still shown from before the connection was lost: the server withdraws it if it is no longer ours
    socket.send(JSON.stringify({ type: "hello", session, showing: current ? current.question_id : null }));
  };
  socket.onmessage = (event) => receive(JSON.parse(event.data));
  socket.onclose = (event) => {
    socket = null;
    if (event.code === 4401) {
      localStorage.removeItem(SESSION_KEY);
      status("Your session has ended; please start again.");
      show("#join");
      return;
    }
    lostAt ??= performance.now();
    status("Connection lost; reconnecting…");
    setTimeout(connect, retryMs);
    retryMs = Math.min(retryMs * 2, 5000);
  };
}

function receive(message) {
  switch (message.type) {
    case "welcome":
      status(message.display_name ? `Connected as ${message.display_name}.` : "Connected.");
      find("#answered").textContent = String(message.answered);
      find("#toolbar").hidden = false;
      reconnectS = message.reconnect_s;
      lostAt = null;
      showQueue(message.waiting, message.average_s);
      clearInterval(queueTimer);
      queueTimer = setInterval(askQueue, message.queue_refresh_s * 1000);
      if (!current) show("#waiting");
      break;
    case "queue":
      showQueue(message.waiting, message.average_s);
      break;
    case "question":
      if (message.open_world && message.kind !== "look") hold({ episode_id: message.episode_id, task: message.task });
      if (message.kind === "question") present(message);
      else presentStep(message);
      break;
    case "holding": // back within the grace time: the episode is still ours
      hold({ episode_id: message.episode_id, task: message.task });
      if (!current) show("#waiting");
      break;
    case "released":
    case "ended":
      if (holding && holding.episode_id === message.episode_id) hold(null);
      find("#note").textContent = message.type === "ended"
        ? `Thank you: the episode is over (${message.outcome === "won" ? "task done" : "task not done"}).`
        : "You were away too long, so the episode went to someone else.";
      if (current && current.episode_id === message.episode_id) current = null;
      if (!current) show("#waiting");
      break;
    case "withdrawn":
      if (isShown(message.question_id)) {
        current = null;
        find("#note").textContent = withdrawnNote(message.reason);
        show("#waiting");
      }
      break;
    case "answered":
      answered(message);
      break;
    case "skipped":
      if (message.skipped && isShown(message.question_id)) skipped.set(message.question_id, current.episode_id);
      dropDraft(message.question_id);
      find("#note").textContent = message.skipped
        ? "You skipped it. It goes to another volunteer who is free; if nobody else is, it comes back to you, and you may skip it again."
        : "That question was no longer yours to skip.";
      finish(message.question_id);
      break;
    case "finished":
      finishStudy(message);
      break;
    case "practice": // the next question is a practice one, scored on the spot
      practice = message;
      break;
    case "admitted":
      practice = null;
      find("#note").textContent = `You passed the practice round (${message.right} of ${message.of} right): the agents' questions come next.`;
      break;
    case "screened_out":
      screenedOut(message);
      break;
    case "replaced":
      status("This page was opened in another tab; continue there.");
      break;
    case "error":
      find(current && current.kind !== "question" ? "#step-error" : "#error").textContent = message.detail;
      break;
  }
}

function answered(message) {
  if (isShown(message.question_id) && current.kind === "look" && !message.late) {
    hold({ episode_id: current.episode_id, task: current.task }); // whoever looks first carries the episode out
  }
  find("#answered").textContent = String(message.answered);
  remember(message.question_id, message.late);
  find("#note").textContent = message.late ? "Your answer came too late to be used; it was kept." : "Thank you, your answer was sent.";
  if (message.episode_over && holding && holding.episode_id === message.episode_over) {
    hold(null);
    find("#note").textContent = "Thank you: the agent's episode is over.";
  }
  finish(message.question_id);
}

// The question or step just offered is on screen: its lease counts down, the volunteer is told (title, chime,
// notification) unless it is the one already shown, and it is scrolled into view, whatever was scrolled before.
function arrive(offered, section, field) {
  const again = isShownAgain(offered);
  current = { ...offered, practice: practice !== null };
  practice = null;
  leaseEnds = performance.now() + offered.lease_s * 1000;
  if (!again) shownAt = performance.now();
  const draft = draftOf(offered);
  find(field).value = draft;
  show(section);
  tick();
  if (!again) questionArrived(offered.kind === "look" ? "Look around, and describe what you see." : offered.question.replace(/^\s*ask:\s*/i, ""));
  find(section).scrollIntoView({ block: "start" });
  find(field).focus({ preventScroll: true });
  return draft;
}

function present(question) {
  find("#practice").hidden = !practice;
  find("#practice").textContent = practice ? `Practice question ${practice.number} of ${practice.of}: it reaches no agent.` : "";
  const asked = question.question.replace(/^\s*ask:\s*/i, "");
  find("#asked").textContent = asked;
  showFacts(find("#briefing"), question.briefing, asked);
  find("#task").textContent = question.task;
  find("#skip").hidden = Boolean(question.open_world); // an open episode's questions are this volunteer's alone
  find("#view").hidden = !question.view;
  if (question.view) find("#view").src = question.view;
  else find("#view").removeAttribute("src");
  showDialogue(find("#dialogue"), question);
  find("#error").textContent = "";
  const draft = arrive(question, "#question", "#answer");
  const cameBack = find("#came-back");
  cameBack.textContent = skipped.get(question.question_id) === question.episode_id
    ? "This question came back to you: no other volunteer was free to take it. Answer it if you can, or skip it again."
    : draft ? "This question came back to you, with what you had typed." : "";
  cameBack.hidden = !cameBack.textContent;
}

// An open world's step: the first look around, or an action of the agent to carry out.
function presentStep(step) {
  find("#step-title").textContent = step.kind === "look" ? "Look around" : "The agent asks you to";
  find("#action").textContent = step.kind === "look" ? "Describe what you see where the task takes place." : step.question;
  find("#step-task").textContent = step.task;
  showDialogue(find("#step-dialogue"), step);
  find("#step-error").textContent = "";
  if (!isShownAgain(step)) choosePhoto(null);
  arrive(step, "#step", "#seen");
}

// The dialogue so far, from what the agent was first told (in the open world, the first look).
function showDialogue(list, offered) {
  list.replaceChildren();
  if (offered.first_observation) {
    const start = element("li", "start");
    start.append(element("span", "said", "(start)"), element("span", "told", offered.first_observation));
    list.append(start);
  }
  for (const turn of offered.dialogue) {
    const item = element("li");
    item.append(element("span", "said", turn.text), element("span", "told", turn.reply));
    list.append(item);
  }
  if (!offered.dialogue.length) list.append(element("li", "", "(This is the agent's first turn.)"));
}

function finish(questionId) {
  if (isShown(questionId)) current = null;
  if (!current) show("#waiting");
}

function send(message) {
  if (!socket || socket.readyState !== WebSocket.OPEN || !current) {
    find("#error").textContent = "Not connected; your answer was not sent. Reconnecting…";
    return;
  }
  if (message.type === "answer") sent.set(current.question_id, message.text);
  socket.send(JSON.stringify({ ...message, question_id: current.question_id }));
}

for (const field of ["#answer", "#seen"]) {
  find(field).addEventListener("input", () => { if (current) keepDraft(current, find(field).value); });
}

find("#agree").addEventListener("change", () => { find("#start").disabled = !find("#agree").checked; });
find("#join-form").addEventListener("submit", join);
find("#answer-form").addEventListener("submit", (event) => {
  event.preventDefault();
  const text = find("#answer").value.trim();
  if (text) send({ type: "answer", text });
});
find("#dont-know").addEventListener("click", () => send({ type: "answer", text: "I don't know." }));
find("#skip").addEventListener("click", () => send({ type: "skip" }));

async function base64Of(file) {
  const bytes = new Uint8Array(await file.arrayBuffer());
  let binary = "";
  for (let i = 0; i < bytes.length; i += 0x8000) binary += String.fromCharCode(...bytes.subarray(i, i + 0x8000));
  return btoa(binary);
}

// What the volunteer sees goes over HTTP, so that a refused photo gets its reason and changes nothing.
async function sendObservation(event) {
  event.preventDefault();
  const step = current;
  const text = find("#seen").value.trim();
  if (!step || !text) return;
  const body = { session: localStorage.getItem(SESSION_KEY), question_id: step.question_id, text };
  const file = find("#photo").files[0];
  if (file) body.photo = { media_type: file.type || "application/octet-stream", data: await base64Of(file) };
  sent.set(step.question_id, file ? `${text} (with a photo)` : text);
  find("#step-done").disabled = true;
  try {
    const reply = await request("/api/volunteers/observations", { method: "POST", body });
    if (!reply.ok) {
      find("#step-error").textContent = reply.error;
      return;
    }
    answered(reply.data);
  } catch {
    find("#step-error").textContent = "Not connected; what you typed was not sent. Please try again.";
  } finally {
    find("#step-done").disabled = false;
  }
}

find("#step-form").addEventListener("submit", sendObservation);

// The chosen photo is shown before it is sent; choosing none (null) clears it.
let photoAddress = null;
function choosePhoto(file) {
  if (photoAddress) URL.revokeObjectURL(photoAddress);
  photoAddress = file ? URL.createObjectURL(file) : null;
  if (!file) find("#photo").value = "";
  find("#photo-preview").hidden = !file;
  if (photoAddress) find("#photo-image").src = photoAddress;
  else find("#photo-image").removeAttribute("src");
}
find("#photo").addEventListener("change", () => choosePhoto(find("#photo").files[0] ?? null));
find("#photo-remove").addEventListener("click", () => choosePhoto(null));
find("#seen").addEventListener("keydown", (event) => {
  if (event.key === "Enter" && !event.shiftKey) { // Shift+Enter for a new line
    event.preventDefault();
    find("#step-form").requestSubmit();
  }
});

function endEpisode(done) {
  if (!holding || !socket || socket.readyState !== WebSocket.OPEN) {
    find("#note").textContent = "Not connected; try again in a moment.";
    return;
  }
  socket.send(JSON.stringify({ type: "end", episode_id: holding.episode_id, done }));
}

// Ending the task is apart from sending a step's Done, and asks to be confirmed.
const confirmEnd = find("#end-confirm");
find("#end-task").addEventListener("click", () => confirmEnd.showModal());
find("#end-cancel").addEventListener("click", () => confirmEnd.close());
for (const [button, done] of [["#task-done", true], ["#task-not-done", false]]) {
  find(button).addEventListener("click", () => {
    confirmEnd.close();
    endEpisode(done);
  });
}

setUpAlerts();
setInterval(tick, 250);
loadConsent().then(connect);
