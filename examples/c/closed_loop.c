/* Closed loops in plain C around homtrack's generated functions, microcontroller style: fixed
 * arrays, no malloc, one shared scratch array. Written by hand; the ht_*.c/.h files and config.h
 * come from generate.py.
 *
 * For S^2 (Corollary 1) and SO(3) (Corollary 2), from each of N_STATES initial states:
 *   1. simulate's discrete map: per step the reference export at t, t + dt/2, t + dt and the
 *      closed-loop export (the plant's RK4 with the controller at every stage); the final errors
 *      against the reference must be below TOL;
 *   2. a sampled-data loop: the guarded controller export once per period, then the plant export
 *      under the held force/torque (as firmware drives a real plant); its error settles at O(dt),
 *      reported but not required below TOL.
 * Output: "traj" lines (the first TRACE states every SAVE_EVERY steps), "final" and "sampled"
 * lines per state, a summary per group. Exit status 0 iff every state of part 1 converged.
 */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "config.h"
#include "ht_s2_ctrl.h"
#include "ht_s2_ctrl_init.h"
#include "ht_s2_loop.h"
#include "ht_s2_plant.h"
#include "ht_s2_ref.h"
#include "ht_so3_ctrl.h"
#include "ht_so3_loop.h"
#include "ht_so3_plant.h"
#include "ht_so3_ref.h"

#define MAX2(a, b) ((a) > (b) ? (a) : (b))
#define WORK                                                                                  \
  MAX2(MAX2(MAX2(HT_S2_REF_WORK_SIZE, HT_S2_CTRL_WORK_SIZE), MAX2(HT_S2_CTRL_INIT_WORK_SIZE,  \
       HT_S2_LOOP_WORK_SIZE)), MAX2(MAX2(HT_S2_PLANT_WORK_SIZE, HT_SO3_REF_WORK_SIZE),          \
       MAX2(MAX2(HT_SO3_CTRL_WORK_SIZE, HT_SO3_LOOP_WORK_SIZE), HT_SO3_PLANT_WORK_SIZE)))

/* The generated functions keep nothing between calls: one scratch array serves them all. */
static double work[WORK];

/* The RK4 nodes whose reference samples a closed-loop step takes (closed_loop.STAGE_NODES). */
static const double NODES[3] = {0.0, 0.5, 1.0};

static double norm3(const double *a, const double *b) {
  double s = 0.0;
  int k;
  for (k = 0; k < 3; ++k) s += (a[k] - b[k]) * (a[k] - b[k]);
  return sqrt(s);
}

static int failed(const char *what, int i, long k, int status) {
  printf("error %s state %d step %ld status %d\n", what, i, k, status);
  return 1;
}

/* ---- S^2 ---- */

static int s2_start(double lift_and_force[HT_S2_CTRL_INIT_STATE_SIZE]) {
  double t0 = 0.0, sample[HT_S2_REF_SAMPLE_SIZE];
  int s = ht_s2_ref(&t0, sample, work);
  return s ? s : ht_s2_ctrl_init(sample, lift_and_force, work); /* q_d(0): the sample's first 3 */
}

static int s2_errors(const double y[6], double t, double *eq, double *ev) {
  double sample[HT_S2_REF_SAMPLE_SIZE];
  int s = ht_s2_ref(&t, sample, work);
  *eq = norm3(y, sample);
  *ev = norm3(y + 3, sample + 3);
  return s;
}

static int s2_simulate(int i, double *eq, double *ev) {
  double st[HT_S2_LOOP_STATE_SIZE], next[HT_S2_LOOP_NEW_STATE_SIZE], init[HT_S2_CTRL_INIT_STATE_SIZE];
  double samples[HT_S2_LOOP_SAMPLES_SIZE];
  const double params[4] = {S2_KP, S2_KD, S2_MASS, DT};
  long k;
  int c, s = s2_start(init);
  if (s) return failed("s2 init", i, 0, s);
  memcpy(st, init, 9 * sizeof(double)); /* the lift Rd at t0 */
  memcpy(st + 9, S2_Q0[i], 3 * sizeof(double));
  memcpy(st + 12, S2_QDOT0[i], 3 * sizeof(double));
  for (k = 0; k < N_STEPS; ++k) {
    for (c = 0; c < 3; ++c) {
      double t = DT * ((double)k + NODES[c]); /* simulate's stage times, t0 + dt (k + c) */
      s = ht_s2_ref(&t, samples + 9 * c, work);
      if (s) return failed("s2 reference", i, k, s);
    }
    s = ht_s2_loop(st, samples, params, next, work);
    if (s) return failed("s2 loop", i, k, s);
    memcpy(st, next, sizeof st);
    if (i < TRACE && (k + 1) % SAVE_EVERY == 0)
      printf("traj s2 %d %ld %.17g %.17g %.17g %.17g %.17g %.17g\n", i, k + 1, st[9], st[10], st[11], st[12],
             st[13], st[14]);
  }
  return s2_errors(st + 9, DT * N_STEPS, eq, ev);
}

static int s2_sampled(int i, double *eq, double *ev) {
  double ctrl[HT_S2_CTRL_STATE_SIZE], ctrl_next[HT_S2_CTRL_NEW_STATE_SIZE], force[HT_S2_CTRL_FORCE_SIZE];
  double y[6], y_next[6], sample[HT_S2_REF_SAMPLE_SIZE];
  const double gains[3] = {S2_KP, S2_KD, S2_MASS}, plant[2] = {S2_MASS, DT};
  long k;
  int s = s2_start(ctrl);
  if (s) return failed("s2 init", i, 0, s);
  memcpy(y, S2_Q0[i], 3 * sizeof(double));
  memcpy(y + 3, S2_QDOT0[i], 3 * sizeof(double));
  for (k = 0; k < N_STEPS; ++k) {
    double t = DT * (double)k;
    s = ht_s2_ref(&t, sample, work);
    if (!s) s = ht_s2_ctrl(ctrl, sample, y, gains, force, ctrl_next, work);
    if (s) return failed("s2 controller", i, k, s);
    memcpy(ctrl, ctrl_next, sizeof ctrl);
    s = ht_s2_plant(y, force, plant, y_next, work);
    if (s) return failed("s2 plant", i, k, s);
    memcpy(y, y_next, sizeof y);
  }
  return s2_errors(y, DT * N_STEPS, eq, ev);
}

/* ---- SO(3) ---- */

/* ||R - R_d||_F and |xi - Ad_{e^-1} xi_d| = |xi - R^T R_d xi_d| (e = R_d^T R). */
static int so3_errors(const double y[12], double t, double *eR, double *exi) {
  double sample[HT_SO3_REF_SAMPLE_SIZE], w[3], s2 = 0.0;
  const double *Rd = sample, *xid = sample + 9, *R = y;
  int a, b, s = ht_so3_ref(&t, sample, work);
  for (a = 0; a < 9; ++a) s2 += (R[a] - Rd[a]) * (R[a] - Rd[a]);
  *eR = sqrt(s2);
  for (a = 0; a < 3; ++a) { /* w = R_d xi_d */
    w[a] = 0.0;
    for (b = 0; b < 3; ++b) w[a] += Rd[3 * a + b] * xid[b];
  }
  s2 = 0.0;
  for (a = 0; a < 3; ++a) { /* xi - R^T w */
    double d = y[9 + a];
    for (b = 0; b < 3; ++b) d -= R[3 * b + a] * w[b];
    s2 += d * d;
  }
  *exi = sqrt(s2);
  return s;
}

static int so3_simulate(int i, double *eR, double *exi) {
  double st[HT_SO3_LOOP_STATE_SIZE], next[HT_SO3_LOOP_NEW_STATE_SIZE], samples[HT_SO3_LOOP_SAMPLES_SIZE];
  const double dt[1] = {DT};
  long k;
  int c, s;
  memcpy(st, SO3_R0[i], 9 * sizeof(double));
  memcpy(st + 9, SO3_XI0[i], 3 * sizeof(double));
  for (k = 0; k < N_STEPS; ++k) {
    for (c = 0; c < 3; ++c) {
      double t = DT * ((double)k + NODES[c]);
      s = ht_so3_ref(&t, samples + HT_SO3_REF_SAMPLE_SIZE * c, work);
      if (s) return failed("so3 reference", i, k, s);
    }
    s = ht_so3_loop(st, samples, dt, next, work);
    if (s) return failed("so3 loop", i, k, s);
    memcpy(st, next, sizeof st);
    if (i < TRACE && (k + 1) % SAVE_EVERY == 0) {
      int a;
      printf("traj so3 %d %ld", i, k + 1);
      for (a = 0; a < 12; ++a) printf(" %.17g", st[a]);
      printf("\n");
    }
  }
  return so3_errors(st, DT * N_STEPS, eR, exi);
}

static int so3_sampled(int i, double *eR, double *exi) {
  double ctrl[HT_SO3_CTRL_STATE_SIZE] = {0.0, 0.0, 0.0}, ctrl_next[HT_SO3_CTRL_NEW_STATE_SIZE];
  double torque[HT_SO3_CTRL_TORQUE_SIZE], y[12], y_next[12], sample[HT_SO3_REF_SAMPLE_SIZE];
  const double dt[1] = {DT};
  long k;
  int s;
  memcpy(y, SO3_R0[i], 9 * sizeof(double));
  memcpy(y + 9, SO3_XI0[i], 3 * sizeof(double));
  for (k = 0; k < N_STEPS; ++k) {
    double t = DT * (double)k;
    s = ht_so3_ref(&t, sample, work);
    if (!s) s = ht_so3_ctrl(ctrl, sample, y, SO3_GAINS[0], torque, ctrl_next, work);
    if (s) return failed("so3 controller", i, k, s);
    memcpy(ctrl, ctrl_next, sizeof ctrl);
    s = ht_so3_plant(y, torque, dt, y_next, work);
    if (s) return failed("so3 plant", i, k, s);
    memcpy(y, y_next, sizeof y);
  }
  return so3_errors(y, DT * N_STEPS, eR, exi);
}

typedef int (*runner)(int, double *, double *);

static int report(const char *name, runner loop, runner sampled) {
  int i, ok = 0;
  double worst = 0.0, worst_sampled = 0.0;
  for (i = 0; i < N_STATES; ++i) {
    double e1, e2, f1, f2;
    if (loop(i, &e1, &e2) || sampled(i, &f1, &f2)) return 1;
    printf("final %s %d %.3e %.3e\n", name, i, e1, e2);
    printf("sampled %s %d %.3e %.3e\n", name, i, f1, f2);
    ok += (e1 < TOL && e2 < TOL);
    worst = MAX2(worst, MAX2(e1, e2));
    worst_sampled = MAX2(worst_sampled, MAX2(f1, f2));
  }
  printf("%s: converged %d/%d to %.0e at t = %g s, worst final error %.3e; sampled-data loop worst %.3e\n", name,
         ok, N_STATES, TOL, DT * N_STEPS, worst, worst_sampled);
  return ok != N_STATES;
}

int main(void) {
  int bad = report("s2", s2_simulate, s2_sampled);
  bad |= report("so3", so3_simulate, so3_sampled);
  return bad;
}
