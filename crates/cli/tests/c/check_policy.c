/* Host check of an exported policy against the Rust policy: reads test_vectors.csv written by
 * `cppo export --test-vectors N` (header line, then one observation per line), runs
 * cppo_policy_mean_action and cppo_policy_action_to_rpm on every observation, and prints
 *
 *   n=<rows> self_test=<0|k> action_max_abs=<e> action_max_rel=<e> rpm_max_rel=<e>
 *
 * where action_max_rel = max |c - r| / max(|r|, 1e-2) over all action entries (relative error,
 * with actions below 0.01 in magnitude measured against 0.01) and rpm_max_rel = max |c - r| / r.
 * Exit status 0 if the file was read completely, 2 on a malformed file. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "cppo_policy.h"

#define STATE_COLUMNS 16
#define COLUMNS (2 + CPPO_OBS_DIM + 2 * CPPO_ACT_DIM + STATE_COLUMNS)

static double absd(double x) { return x < 0.0 ? -x : x; }

int main(int argc, char **argv)
{
    static char line[1 << 16];
    FILE *f;
    long rows = 0;
    double act_abs = 0.0, act_rel = 0.0, rpm_rel = 0.0;
    int st;
    if (argc != 2) {
        fprintf(stderr, "usage: %s test_vectors.csv\n", argv[0]);
        return 2;
    }
    f = fopen(argv[1], "r");
    if (f == NULL || fgets(line, sizeof line, f) == NULL) {
        fprintf(stderr, "%s: cannot read the header\n", argv[1]);
        return 2;
    }
    while (fgets(line, sizeof line, f) != NULL) {
        double v[COLUMNS];
        float obs[CPPO_OBS_DIM], act[CPPO_ACT_DIM], rpm[CPPO_ACT_DIM];
        char *p = line;
        int k, j;
        for (k = 0; k < COLUMNS; ++k) {
            char *end;
            v[k] = strtod(p, &end);
            if (end == p || (*end != ',' && *end != '\n' && *end != '\0')) {
                fprintf(stderr, "%s: row %ld, column %d is not a number\n", argv[1], rows + 1, k);
                return 2;
            }
            p = *end == ',' ? end + 1 : end;
        }
        for (k = 0; k < CPPO_OBS_DIM; ++k) {
            obs[k] = (float)v[2 + k];
        }
        cppo_policy_mean_action(obs, act);
        cppo_policy_action_to_rpm(act, rpm);
        for (j = 0; j < CPPO_ACT_DIM; ++j) {
            double r = v[2 + CPPO_OBS_DIM + j];
            double rr = v[2 + CPPO_OBS_DIM + CPPO_ACT_DIM + j];
            double e = absd((double)act[j] - r);
            double scale = absd(r) > 1e-2 ? absd(r) : 1e-2;
            if (!(e <= act_abs)) act_abs = e;          /* NaN propagates into the maximum */
            if (!(e / scale <= act_rel)) act_rel = e / scale;
            e = absd((double)rpm[j] - rr) / rr;
            if (!(e <= rpm_rel)) rpm_rel = e;
        }
        ++rows;
    }
    fclose(f);
    st = cppo_policy_self_test();
    printf("n=%ld self_test=%d action_max_abs=%.3e action_max_rel=%.3e rpm_max_rel=%.3e\n", rows, st,
           act_abs, act_rel, rpm_rel);
    return 0;
}
