// What the page measures of itself, on `window.__dashboardStats`: the browser tests read
// it to see the plots receive data, and the soak measurement reads the redraw rate.
export interface DashboardStats {
  /** requestAnimationFrame callbacks since load, and their rate over the last second. */
  frames: number;
  fps: number;
  /** Live plot redraws (frames that had new samples), and their rate. */
  redraws: number;
  redrawsPerS: number;
  /** Live samples received (all sessions), and points in the live plots now. */
  samples: number;
  livePoints: number;
  /** Points in the session page's replayed plots. */
  replayPoints: number;
  /** WebSocket connections opened (more than one: it reconnected). */
  connections: number;
  connection: string;
  badFrames: number;
  lagged: number;
  /** Live EVSE polls received (`charging` messages, all sessions). */
  chargingPolls: number;
  /** Points in the session page's charging plot. */
  chargingPoints: number;
}

export const stats: DashboardStats = {
  frames: 0,
  fps: 0,
  redraws: 0,
  redrawsPerS: 0,
  samples: 0,
  livePoints: 0,
  replayPoints: 0,
  connections: 0,
  connection: 'stopped',
  badFrames: 0,
  lagged: 0,
  chargingPolls: 0,
  chargingPoints: 0,
};

declare global {
  interface Window {
    __dashboardStats: DashboardStats;
  }
}

window.__dashboardStats = stats;
