// Telling a volunteer whose eyes are elsewhere that a question arrived: the tab's title, a short chime made with
// WebAudio (no sound file; the volunteer can turn it off), and a browser notification once they allow it.
import { find } from "./common.js";

const SOUND_KEY = "askloop.volunteer.sound";
const QUIET_TITLE = document.title;
let audio = null; // made on the volunteer's first click: browsers let a page play sound only after one

function soundOn() {
  return localStorage.getItem(SOUND_KEY) !== "off";
}

/** Allow the chime from now on: called on a click (a page may start audio only then). */
export function unlockSound() {
  if (!audio && window.AudioContext) audio = new AudioContext();
  if (audio && audio.state === "suspended") audio.resume();
}

function chime() {
  if (!audio || !soundOn()) return;
  const start = audio.currentTime;
  const tone = audio.createOscillator();
  const volume = audio.createGain();
  tone.frequency.setValueAtTime(880, start);
  tone.frequency.setValueAtTime(660, start + 0.12);
  volume.gain.setValueAtTime(0.0001, start);
  volume.gain.exponentialRampToValueAtTime(0.25, start + 0.02);
  volume.gain.exponentialRampToValueAtTime(0.0001, start + 0.35);
  tone.connect(volume).connect(audio.destination);
  tone.start(start);
  tone.stop(start + 0.4);
}

function notify(text) {
  if (!window.Notification || Notification.permission !== "granted") return;
  if (document.visibilityState === "visible" && document.hasFocus()) return; // the page itself says so
  const shown = new Notification("An agent asks you", { body: text, tag: "askloop-question" });
  shown.onclick = () => {
    window.focus();
    shown.close();
  };
}

/** A question (or a step) arrived: `text` is what it asks. */
export function questionArrived(text) {
  document.title = `(1) A question for you · ${QUIET_TITLE}`;
  chime();
  notify(text);
}

/** No question is held any more. */
export function questionGone() {
  document.title = QUIET_TITLE;
}

function showNotifyButton() {
  find("#notify").hidden = !window.Notification || Notification.permission !== "default";
}

/** Wire the page's sound switch and notification button. */
export function setUpAlerts() {
  const sound = find("#sound");
  sound.checked = soundOn();
  sound.addEventListener("change", () => {
    localStorage.setItem(SOUND_KEY, sound.checked ? "on" : "off");
    if (sound.checked) unlockSound();
  });
  find("#notify").addEventListener("click", async () => {
    unlockSound();
    await Notification.requestPermission();
    showNotifyButton();
  });
  showNotifyButton();
  document.addEventListener("click", unlockSound, { once: true });
}
