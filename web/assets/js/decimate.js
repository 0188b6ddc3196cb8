// Display decimation of a finished run: thousands of samples per panel, not millions.

/**
 * Min/max decimation for display: each of `buckets` time slices becomes two points holding
 * every series' smallest and largest value in it (in the order they occurred), so a torque
 * spike of one sample still shows at full height. Returns [t, ...series] as Float64Arrays.
 */
export function decimateMinMax(t, series, buckets) {
  const n = t.length;
  if (n <= buckets * 2) return [Float64Array.from(t), ...series.map((s) => Float64Array.from(s))];
  const outT = new Float64Array(buckets * 2);
  const outs = series.map(() => new Float64Array(buckets * 2));
  for (let b = 0; b < buckets; b++) {
    const i0 = Math.floor((b * n) / buckets);
    const i1 = Math.max(i0 + 1, Math.floor(((b + 1) * n) / buckets));
    outT[2 * b] = t[i0];
    outT[2 * b + 1] = t[i1 - 1];
    series.forEach((s, k) => {
      let lo = i0;
      let hi = i0;
      for (let i = i0; i < i1; i++) {
        if (s[i] < s[lo]) lo = i;
        if (s[i] > s[hi]) hi = i;
      }
      const [first, second] = lo <= hi ? [lo, hi] : [hi, lo];
      outs[k][2 * b] = s[first];
      outs[k][2 * b + 1] = s[second];
    });
  }
  return [outT, ...outs];
}
