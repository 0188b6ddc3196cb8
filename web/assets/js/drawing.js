// The two links drawn from the live state (paper Fig. 2): joint O (the motor) at the
// centre, link 1 at the absolute angle θ1 to A, link 2 at θ2 from A; angles from the
// horizontal, y up. The reference θ1 is a dashed ghost of link 1, the torque an arc at O.

const LINK1 = '#1f4fb4';
const LINK2 = '#e07b00';
const REF = '#d62728';

export class PendulumDrawing {
  /** A canvas of `size` CSS pixels for links of `l1`, `l2` metres. */
  constructor(size, l1, l2) {
    this.canvas = document.createElement('canvas');
    this.canvas.className = 'pendulum';
    this.canvas.setAttribute('role', 'img');
    this.size = size;
    this.setLengths(l1, l2);
    const dpr = window.devicePixelRatio || 1;
    this.canvas.width = Math.round(size * dpr);
    this.canvas.height = Math.round(size * dpr);
    this.canvas.style.width = `${size}px`;
    this.canvas.style.height = `${size}px`;
    this.ctx = this.canvas.getContext('2d');
    this.ctx.scale(dpr, dpr);
    this.uMax = 1;
    this.draws = 0;
    this.state = null;
  }

  setLengths(l1, l2) {
    this.l1 = l1;
    this.l2 = l2;
  }

  /** Draws θ1, θ2 (rad), the reference θ1 and the torque u (N·m). */
  draw(theta1, theta2, ref1, u) {
    this.state = { theta1, theta2, ref1, u };
    this.draws++;
    const { ctx, size } = this;
    const c = size / 2;
    const scale = (size / 2 - 14) / (this.l1 + this.l2);
    ctx.clearRect(0, 0, size, size);
    // The plane: a faint circle of reach and the horizontal through O.
    ctx.strokeStyle = '#e6e6e6';
    ctx.lineWidth = 1;
    ctx.beginPath();
    ctx.arc(c, c, (this.l1 + this.l2) * scale, 0, 2 * Math.PI);
    ctx.moveTo(8, c);
    ctx.lineTo(size - 8, c);
    ctx.stroke();
    const ax = c + this.l1 * scale * Math.cos(theta1);
    const ay = c - this.l1 * scale * Math.sin(theta1);
    const bx = ax + this.l2 * scale * Math.cos(theta2);
    const by = ay - this.l2 * scale * Math.sin(theta2);
    if (Number.isFinite(ref1)) {
      ctx.setLineDash([6, 5]);
      ctx.strokeStyle = REF;
      ctx.lineWidth = 2;
      ctx.beginPath();
      ctx.moveTo(c, c);
      ctx.lineTo(c + this.l1 * scale * Math.cos(ref1), c - this.l1 * scale * Math.sin(ref1));
      ctx.stroke();
      ctx.setLineDash([]);
    }
    // Torque: an arc around O whose length shows |u| / u_max, arrowhead in its sense.
    if (Number.isFinite(u) && u !== 0) {
      this.uMax = Math.max(this.uMax * 0.999, Math.abs(u));
      const frac = Math.min(1, Math.abs(u) / this.uMax);
      const r = 22;
      const a0 = -theta1;
      const a1 = a0 - Math.sign(u) * frac * Math.PI * 0.9;
      ctx.strokeStyle = '#444';
      ctx.lineWidth = 2;
      ctx.beginPath();
      ctx.arc(c, c, r, a0, a1, u > 0);
      ctx.stroke();
      const ex = c + r * Math.cos(a1);
      const ey = c + r * Math.sin(a1);
      const tangent = a1 - Math.sign(u) * Math.PI / 2;
      ctx.beginPath();
      ctx.moveTo(ex, ey);
      ctx.lineTo(ex - 7 * Math.cos(tangent - 0.5), ey - 7 * Math.sin(tangent - 0.5));
      ctx.lineTo(ex - 7 * Math.cos(tangent + 0.5), ey - 7 * Math.sin(tangent + 0.5));
      ctx.closePath();
      ctx.fillStyle = '#444';
      ctx.fill();
    }
    ctx.lineCap = 'round';
    ctx.lineWidth = 9;
    ctx.strokeStyle = LINK1;
    ctx.beginPath();
    ctx.moveTo(c, c);
    ctx.lineTo(ax, ay);
    ctx.stroke();
    ctx.lineWidth = 7;
    ctx.strokeStyle = LINK2;
    ctx.beginPath();
    ctx.moveTo(ax, ay);
    ctx.lineTo(bx, by);
    ctx.stroke();
    for (const [x, y, r, fill] of [[c, c, 8, '#222'], [ax, ay, 5, '#fff']]) {
      ctx.beginPath();
      ctx.arc(x, y, r, 0, 2 * Math.PI);
      ctx.fillStyle = fill;
      ctx.fill();
      ctx.lineWidth = 2;
      ctx.strokeStyle = '#222';
      ctx.stroke();
    }
    ctx.fillStyle = '#222';
    ctx.font = '12px system-ui, sans-serif';
    ctx.fillText('O', c - 18, c + 18);
    ctx.fillText('A', ax + 8, ay + 4);
    this.canvas.setAttribute('aria-label',
      `Pendulum: θ1 ${theta1.toFixed(3)} rad, θ2 ${theta2.toFixed(3)} rad, torque ${Number.isFinite(u) ? u.toFixed(3) : '—'} N·m`);
  }
}
