// How a run ended, in the words the outcome banner uses: finished (and whether θ1 settled),
// stopped (by whom), faulted (why). The summary's settling time is the test of "settled":
// θ1 stays within 1° of its final value to the end (for swing-up: both links upright, at
// rest, to the end).

import { fmt } from './dom.js';

/**
 * @param {object} run  a RunInfo: `state`, `reason`, `summary`, `config.controller.kind`
 * @returns {{kind: string, title: string, detail: string} | null}  null while it goes on
 */
export function outcome(run) {
  const s = run.summary;
  const kind = run.config && run.config.controller && run.config.controller.kind;
  const swingUp = kind === 'swing_up' || kind === 'trajectory_swing_up';
  const ran = s ? ` after ${fmt(s.duration_s, 4)} s` : '';
  switch (run.state) {
    case 'finished':
      if (!s) return { kind: 'finished', title: 'Finished', detail: `The maneuver ran its whole duration${ran}.` };
      if (s.settling_time_s == null) {
        return {
          kind: 'unsettled',
          title: 'Finished, but did not settle',
          detail: swingUp
            ? `The run ended${ran} without the pendulum balanced upright at rest.`
            : `θ₁ never stayed within 1° of its final value (the run ended${ran}).`,
        };
      }
      return {
        kind: 'settled',
        title: 'Finished and settled',
        detail: swingUp
          ? `Balanced upright from ${fmt(s.settling_time_s, 4)} s to the end${ran}.`
          : `θ₁ stayed within 1° of its final value from ${fmt(s.settling_time_s, 4)} s on (the run ended${ran}).`,
      };
    case 'stopped':
      return { kind: 'stopped', title: `Stopped: ${run.reason || 'by request'}`, detail: `Torque was set to zero${ran}.` };
    case 'faulted':
      return { kind: 'faulted', title: `Faulted: ${run.reason || 'no reason given'}`, detail: `Torque was set to zero${ran}.` };
    default:
      return null;
  }
}
