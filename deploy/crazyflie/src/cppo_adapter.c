/* cppo_adapter.c -- see cppo_adapter.h. */
#include "cppo_adapter.h"

#include <math.h>

#define CPPO_PI_F 3.14159265358979f

#if CPPO_OBS_KINEMATICS != 0
#error "cppo_adapter expects the 12 kinematic values first"
#endif

static float clampf(float x, float lo, float hi) { return x < lo ? lo : (x > hi ? hi : x); }

/* Nearest boundary point of the box [lo, hi] (d axes) to q, and the signed distance:
 * the same rule as cppo-env's box_query (outside: clamp; inside: the nearest face). */
static float box_query(int d, const float *q, const float *lo, const float *hi, float *point)
{
    int i, inside = 1;
    float best, d2 = 0.0f;
    for (i = 0; i < d; ++i) {
        if (q[i] < lo[i] || q[i] > hi[i]) {
            inside = 0;
        }
        point[i] = clampf(q[i], lo[i], hi[i]);
    }
    if (!inside) {
        for (i = 0; i < d; ++i) {
            d2 += (point[i] - q[i]) * (point[i] - q[i]);
        }
        return sqrtf(d2);
    }
    best = 3.0e38f;
    for (i = 0; i < d; ++i) {
        point[i] = q[i];
    }
    {
        int axis = 0;
        float face = lo[0];
        for (i = 0; i < d; ++i) {
            float g_lo = q[i] - lo[i], g_hi = hi[i] - q[i];
            if (g_lo < best) {
                best = g_lo;
                axis = i;
                face = lo[i];
            }
            if (g_hi < best) {
                best = g_hi;
                axis = i;
                face = hi[i];
            }
        }
        point[axis] = face;
    }
    return -best;
}

float cppo_obstacle_query(const cppo_obstacle_t *o, const float p[3], float to_surface[3])
{
    int i;
    float dist, s[3];
    if (o->kind == CPPO_OBSTACLE_SPHERE) {
        float d[3], n;
        for (i = 0; i < 3; ++i) {
            d[i] = p[i] - o->center[i];
        }
        n = sqrtf(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
        for (i = 0; i < 3; ++i) {
            float dir = n > 0.0f ? d[i] / n : (i == 0 ? 1.0f : 0.0f);
            s[i] = o->center[i] + o->size[0] * dir;
        }
        dist = n - o->size[0];
    } else if (o->kind == CPPO_OBSTACLE_BOX) {
        float lo[3], hi[3];
        for (i = 0; i < 3; ++i) {
            lo[i] = o->center[i] - o->size[i];
            hi[i] = o->center[i] + o->size[i];
        }
        dist = box_query(3, p, lo, hi, s);
    } else { /* cylinder: a rectangle [-R, R] x [0, H] in the (radial, z) half-plane */
        float dx = p[0] - o->center[0], dy = p[1] - o->center[1];
        float r = sqrtf(dx * dx + dy * dy);
        float ux = r > 0.0f ? dx / r : 1.0f, uy = r > 0.0f ? dy / r : 0.0f;
        float q[2], lo[2], hi[2], pt[2];
        q[0] = r;
        q[1] = p[2];
        lo[0] = -o->size[0];
        lo[1] = 0.0f;
        hi[0] = o->size[0];
        hi[1] = o->size[1];
        dist = box_query(2, q, lo, hi, pt);
        s[0] = o->center[0] + pt[0] * ux;
        s[1] = o->center[1] + pt[0] * uy;
        s[2] = pt[1];
    }
    for (i = 0; i < 3; ++i) {
        to_surface[i] = s[i] - p[i];
    }
    return dist;
}

static float obstacle_size(const cppo_obstacle_t *o)
{
    if (o->kind == CPPO_OBSTACLE_BOX) {
        float m = o->size[0] > o->size[1] ? o->size[0] : o->size[1];
        return m > o->size[2] ? m : o->size[2];
    }
    return o->size[0];
}

void cppo_quat_to_rpy(const float q[4], float rpy[3])
{
    float x = q[0], y = q[1], z = q[2], w = q[3];
    float sarg = -2.0f * (x * z - w * y);
    if (sarg <= -0.99999f) {
        rpy[0] = 0.0f;
        rpy[1] = -0.5f * CPPO_PI_F;
        rpy[2] = 2.0f * atan2f(x, -y);
    } else if (sarg >= 0.99999f) {
        rpy[0] = 0.0f;
        rpy[1] = 0.5f * CPPO_PI_F;
        rpy[2] = 2.0f * atan2f(-x, y);
    } else {
        rpy[0] = atan2f(2.0f * (y * z + w * x), w * w - x * x - y * y + z * z);
        rpy[1] = asinf(sarg);
        rpy[2] = atan2f(2.0f * (x * y + w * z), w * w + x * x - y * y - z * z);
    }
}

void cppo_body_to_world(const float q[4], const float v[3], float out[3])
{
    float x = q[0], y = q[1], z = q[2], w = q[3];
    float n2 = x * x + y * y + z * z + w * w;
    float s = n2 > 0.0f ? 2.0f / n2 : 0.0f;
    float xs = x * s, ys = y * s, zs = z * s;
    float wx = w * xs, wy = w * ys, wz = w * zs;
    float xx = x * xs, xy = x * ys, xz = x * zs;
    float yy = y * ys, yz = y * zs, zz = z * zs;
    float r[3][3];
    int i;
    r[0][0] = 1.0f - (yy + zz);
    r[0][1] = xy - wz;
    r[0][2] = xz + wy;
    r[1][0] = xy + wz;
    r[1][1] = 1.0f - (xx + zz);
    r[1][2] = yz - wx;
    r[2][0] = xz - wy;
    r[2][1] = yz + wx;
    r[2][2] = 1.0f - (xx + yy);
    for (i = 0; i < 3; ++i) {
        out[i] = r[i][0] * v[0] + r[i][1] * v[1] + r[i][2] * v[2];
    }
}

void cppo_history_reset(cppo_history_t *h)
{
    int i;
    for (i = 0; i < CPPO_HISTORY_LEN; ++i) {
        h->actions[i] = 0.0f;
    }
    for (i = 0; i < 3; ++i) {
        h->disturbance[i] = 0.0f;
        h->last_vel[i] = 0.0f;
    }
    h->thrust = 0.0f;
    h->observed = 0;
}

void cppo_history_observe(cppo_history_t *h, const cppo_state_t *s)
{
#if CPPO_OBS_DISTURBANCE >= 0
    int i;
    static const float up[3] = {0.0f, 0.0f, 1.0f};
    float body_z[3];
    if (!h->observed) {
        for (i = 0; i < 3; ++i) {
            h->last_vel[i] = s->vel[i];
        }
        h->observed = 1;
        return;
    }
    cppo_body_to_world(s->quat, up, body_z);
    for (i = 0; i < 3; ++i) {
        float measured = (s->vel[i] - h->last_vel[i]) * (float)CPPO_CTRL_HZ;
        float expected = h->thrust / CPPO_NOMINAL_MASS * body_z[i] - (i == 2 ? CPPO_GRAVITY : 0.0f);
        h->disturbance[i] += CPPO_DISTURBANCE_ALPHA * (measured - expected - h->disturbance[i]);
        h->last_vel[i] = s->vel[i];
    }
#else
    (void)h;
    (void)s;
#endif
}

void cppo_history_push(cppo_history_t *h, const float action[CPPO_ACT_DIM])
{
#if CPPO_OBS_DISTURBANCE >= 0
    {
        float rpm[CPPO_ACT_DIM];
        int j;
        cppo_policy_action_to_rpm(action, rpm);
        h->thrust = 0.0f;
        for (j = 0; j < CPPO_ACT_DIM; ++j) {
            h->thrust += CPPO_NOMINAL_KF * rpm[j] * rpm[j];
        }
    }
#endif
#if CPPO_OBS_LAST_ACTION_COUNT > 0
    int i;
    for (i = 0; i + CPPO_ACT_DIM < CPPO_HISTORY_LEN; ++i) {
        h->actions[i] = h->actions[i + CPPO_ACT_DIM];
    }
    for (i = 0; i < CPPO_ACT_DIM; ++i) {
        h->actions[CPPO_HISTORY_LEN - CPPO_ACT_DIM + i] = clampf(action[i], -1.0f, 1.0f);
    }
#else
    (void)h;
    (void)action;
#endif
}

void cppo_build_observation(const cppo_state_t *s, const float goal[3],
                            const cppo_obstacle_t *obstacles, int n_obstacles,
                            const cppo_history_t *history, float obs[CPPO_OBS_DIM])
{
    int i;
    float rpy[3], gyro[3], w[3];
    for (i = 0; i < 3; ++i) {
        gyro[i] = s->gyro_dps[i] * (CPPO_PI_F / 180.0f);
    }
    cppo_quat_to_rpy(s->quat, rpy);
    cppo_body_to_world(s->quat, gyro, w);
    for (i = 0; i < 3; ++i) {
        obs[i] = s->pos[i];
        obs[3 + i] = rpy[i];
        obs[6 + i] = s->vel[i];
        obs[9 + i] = w[i];
    }
#if CPPO_OBS_GOAL >= 0
    for (i = 0; i < 3; ++i) {
        obs[CPPO_OBS_GOAL + i] = goal[i] - s->pos[i];
    }
#else
    (void)goal;
#endif
#if CPPO_OBS_OBSTACLE_SLOTS > 0
    {
        /* Nearest first; equal distances keep table order (insertion sort is stable). */
        enum { MAX_TABLE = 16 };
        float dist[MAX_TABLE], vec[MAX_TABLE][3];
        int order[MAX_TABLE], n = n_obstacles < MAX_TABLE ? n_obstacles : MAX_TABLE, k, j;
        for (k = 0; k < n; ++k) {
            dist[k] = cppo_obstacle_query(&obstacles[k], s->pos, vec[k]);
            order[k] = k;
        }
        for (k = 1; k < n; ++k) {
            int v = order[k];
            for (j = k - 1; j >= 0 && dist[order[j]] > dist[v]; --j) {
                order[j + 1] = order[j];
            }
            order[j + 1] = v;
        }
        for (k = 0; k < CPPO_OBS_OBSTACLE_SLOTS; ++k) {
            float *out = obs + CPPO_OBS_OBSTACLES + k * CPPO_OBS_OBSTACLE_FEATURES;
            if (k < n) {
                int o = order[k];
                out[0] = vec[o][0];
                out[1] = vec[o][1];
                out[2] = vec[o][2];
                out[3] = dist[o];
                out[4] = obstacle_size(&obstacles[o]);
                out[5] = 1.0f;
            } else {
                for (j = 0; j < CPPO_OBS_OBSTACLE_FEATURES; ++j) {
                    out[j] = 0.0f;
                }
            }
        }
    }
#else
    (void)obstacles;
    (void)n_obstacles;
#endif
#if CPPO_OBS_DISTURBANCE >= 0
    for (i = 0; i < 3; ++i) {
        obs[CPPO_OBS_DISTURBANCE + i] = history->disturbance[i];
    }
#endif
#if CPPO_OBS_ACTION_DELAY >= 0
    obs[CPPO_OBS_ACTION_DELAY] = (float)CPPO_ACTION_DELAY_STEPS;
#endif
#if CPPO_OBS_LAST_ACTION_COUNT > 0
    for (i = 0; i < CPPO_HISTORY_LEN; ++i) {
        obs[CPPO_OBS_LAST_ACTIONS + i] = history->actions[i];
    }
#elif CPPO_OBS_DISTURBANCE < 0
    (void)history;
#endif
}
