// What the pages share: finding their elements, making new ones, and asking the server. An ES module, loaded
// as it is (no build step). Text from agents, volunteers and worlds goes in as textContent, never as HTML.

/** The page's first element that `selector` matches. */
export const find = (selector) => document.querySelector(selector);

/** A new `tag` element of class `className` holding `text` (as text: a null or undefined `text` leaves it empty). */
export function element(tag, className, text) {
  const node = document.createElement(tag);
  if (className) node.className = className;
  if (text !== undefined && text !== null) node.textContent = String(text);
  return node;
}

/** Shows the one of `sections` (selectors) that is `shown` and hides the others. */
export function showOnly(sections, shown) {
  for (const section of sections) find(section).hidden = section !== shown;
}

/** What went wrong, in one sentence: the server's `detail` (every error it answers has one), or the HTTP status. */
function describeFailure(data, response) {
  const detail = data && data.detail;
  if (typeof detail === "string") return detail;
  return `${response.status} ${response.statusText}`;
}

/**
 * Asks the server, with `body` (if any) sent as JSON: `{ok, status, data, error}`, with the answer's JSON as `data`
 * (null when it has none) and `error` saying what went wrong when not `ok`. Throws only when the server did not answer.
 */
export async function request(path, { method = "GET", body = undefined, headers = {} } = {}) {
  let response;
  try {
    response = await fetch(path, {
      method,
      headers: body === undefined ? headers : { ...headers, "content-type": "application/json" },
      body: body === undefined ? undefined : JSON.stringify(body),
    });
  } catch (error) {
    throw new Error(`The server did not answer (${error.message}).`);
  }
  const data = response.status === 204 ? null : await response.json().catch(() => null);
  return { ok: response.ok, status: response.status, data, error: response.ok ? "" : describeFailure(data, response) };
}
