// Fixed-capacity ring buffers for live telemetry: every array is allocated once, when the
// plot is made, so the page's memory does not grow with the length of a run. The oldest
// sample is overwritten when the ring is full.

export class Ring {
  /** `columns` series of `capacity` doubles each. */
  constructor(capacity, columns) {
    this.capacity = capacity;
    this.cols = Array.from({ length: columns }, () => new Float64Array(capacity));
    // The ordered copy handed to the plots, also preallocated.
    this.view = Array.from({ length: columns }, () => new Float64Array(capacity));
    this.head = 0; // next write position
    this.len = 0;
  }

  clear() {
    this.head = 0;
    this.len = 0;
  }

  /** Appends one row (one value per column). */
  push(row) {
    const i = this.head;
    for (let c = 0; c < this.cols.length; c++) this.cols[c][i] = row[c];
    this.head = (i + 1) % this.capacity;
    if (this.len < this.capacity) this.len++;
  }

  /** The latest value of column `c` (NaN when empty). */
  last(c) {
    if (this.len === 0) return NaN;
    return this.cols[c][(this.head - 1 + this.capacity) % this.capacity];
  }

  /** The rows oldest first, as views of length `len` into the preallocated copy. */
  ordered() {
    const start = (this.head - this.len + this.capacity) % this.capacity;
    const first = Math.min(this.len, this.capacity - start);
    const out = new Array(this.cols.length);
    for (let c = 0; c < this.cols.length; c++) {
      const src = this.cols[c];
      const dst = this.view[c];
      dst.set(src.subarray(start, start + first), 0);
      if (first < this.len) dst.set(src.subarray(0, this.len - first), first);
      out[c] = dst.subarray(0, this.len);
    }
    return out;
  }
}
