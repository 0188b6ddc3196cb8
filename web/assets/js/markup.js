// Help texts come from the server's OpenAPI descriptions, which are its Rust doc comments:
// `code`, [`Item`] links, p_{j+1}, e^{s Ts}, and one-letter subscripts (y_k). `rich` turns
// that into nodes for the page (code, sub and sup elements, built without innerHTML); `plain`
// into text for a tooltip, where no element can go. Nothing else is interpreted.

// A code span, optionally as an intra-doc link ([`x`], [`x`](path)); a braced sub- or
// superscript; a one-letter subscript after a one-letter symbol (p_j, x̂_k, not i_g2).
const TOKEN = /\[`([^`]+)`\](?:\([^)]*\))?|`([^`]+)`|([_^])\{([^{}]*)\}|(?<=(?:^|[^\p{L}\p{N}_])\p{L}\p{M}*)_([\p{L}\p{N}])(?![\p{L}\p{N}_])/gu;

const SUB = { 0: '₀', 1: '₁', 2: '₂', 3: '₃', 4: '₄', 5: '₅', 6: '₆', 7: '₇', 8: '₈', 9: '₉', '+': '₊', '-': '₋', '−': '₋', '=': '₌', '(': '₍', ')': '₎', a: 'ₐ', e: 'ₑ', h: 'ₕ', i: 'ᵢ', j: 'ⱼ', k: 'ₖ', l: 'ₗ', m: 'ₘ', n: 'ₙ', o: 'ₒ', p: 'ₚ', r: 'ᵣ', s: 'ₛ', t: 'ₜ', u: 'ᵤ', v: 'ᵥ', x: 'ₓ' };
const SUP = { 0: '⁰', 1: '¹', 2: '²', 3: '³', 4: '⁴', 5: '⁵', 6: '⁶', 7: '⁷', 8: '⁸', 9: '⁹', '+': '⁺', '-': '⁻', '−': '⁻', '=': '⁼', '(': '⁽', ')': '⁾', a: 'ᵃ', b: 'ᵇ', c: 'ᶜ', d: 'ᵈ', e: 'ᵉ', f: 'ᶠ', g: 'ᵍ', h: 'ʰ', i: 'ⁱ', j: 'ʲ', k: 'ᵏ', l: 'ˡ', m: 'ᵐ', n: 'ⁿ', o: 'ᵒ', p: 'ᵖ', r: 'ʳ', s: 'ˢ', t: 'ᵗ', u: 'ᵘ', v: 'ᵛ', w: 'ʷ', x: 'ˣ', y: 'ʸ', z: 'ᶻ', T: 'ᵀ' };

/** Each piece of `text`: `{text}` as it is, or `{code}`, `{sub}`, `{sup}`. */
function pieces(text) {
  const out = [];
  let at = 0;
  for (const m of String(text || '').matchAll(TOKEN)) {
    if (m.index > at) out.push({ text: text.slice(at, m.index) });
    if (m[1] !== undefined || m[2] !== undefined) out.push({ code: m[1] ?? m[2] });
    else if (m[3] !== undefined) out.push({ [m[3] === '_' ? 'sub' : 'sup']: m[4] });
    else out.push({ sub: m[5] });
    at = m.index + m[0].length;
  }
  if (at < String(text || '').length) out.push({ text: text.slice(at) });
  return out;
}

/** `text` as nodes: code spans as <code>, subscripts as <sub>, superscripts as <sup>. */
export function rich(text) {
  return pieces(text).map((p) => {
    if ('text' in p) return document.createTextNode(p.text);
    const el = document.createElement('code' in p ? 'code' : 'sub' in p ? 'sub' : 'sup');
    el.textContent = p.code ?? p.sub ?? p.sup;
    return el;
  });
}

/** `text` for a tooltip: code spans bare, scripts in Unicode where every character has
 *  a form (p_{j+1} → pⱼ₊₁), else in parentheses (e^{s Ts} → e^(s Ts)). */
export function plain(text) {
  return pieces(text).map((p) => {
    if ('text' in p) return p.text;
    if ('code' in p) return p.code;
    const [table, mark, s] = 'sub' in p ? [SUB, '_', p.sub] : [SUP, '^', p.sup];
    const chars = [...s];
    return chars.every((c) => c in table) ? chars.map((c) => table[c]).join('') : `${mark}(${s})`;
  }).join('');
}
