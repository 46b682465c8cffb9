// A problem+json answer (RFC 9457) shown in an error box: one line with the status, then each
// field problem with its JSON path. The scenario editor and the sweep editor both use it.

/** Fills `box` with `problem` (answer of HTTP `status`) and marks `input` (if any) invalid. */
export function showProblem(box, input, problem, status) {
  box.className = 'errors';
  box.replaceChildren();
  const errs = problem?.errors ?? [];
  const head = document.createElement('p');
  head.style.margin = '0';
  // With a list below, the detail would repeat it: say how many instead.
  head.textContent = errs.length
    ? `${status}: ${problem?.title ?? 'refused'}, ${errs.length} problem(s):`
    : `${status}: ${problem?.detail ?? problem?.title ?? 'request failed'}`;
  box.append(head);
  if (errs.length) {
    const ul = document.createElement('ul');
    ul.className = 'error-list';
    for (const e of errs) {
      const li = document.createElement('li');
      const code = document.createElement('code');
      code.className = 'error-path';
      code.textContent = e.path || '(document)';
      li.append(code, document.createTextNode(': ' + e.message));
      ul.append(li);
    }
    box.append(ul);
  }
  input?.setAttribute('aria-invalid', 'true');
}
