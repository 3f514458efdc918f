/* cppo_scenario.h -- the compiled-in obstacle table and goal the app flies with (world
 * frame of the positioning system, m). By default the layout the policy was trained on, as
 * exported in cppo_policy.h; define CPPO_APP_OBSTACLES / CPPO_APP_GOAL (e.g. with -D or in
 * this file) to fly another one. Policies trained on random layouts need them. */
#ifndef CPPO_SCENARIO_H
#define CPPO_SCENARIO_H

#include "cppo_policy.h"

#ifndef CPPO_APP_GOAL
#if CPPO_TRAINED_LAYOUT
#define CPPO_APP_GOAL CPPO_TRAINED_GOAL
#else
#error "the policy was trained on random layouts: define CPPO_APP_GOAL {x, y, z}"
#endif
#endif

#ifndef CPPO_APP_OBSTACLES
#if CPPO_TRAINED_LAYOUT && CPPO_TRAINED_OBSTACLE_COUNT > 0
#define CPPO_APP_OBSTACLES CPPO_TRAINED_OBSTACLES
#else
#error "define CPPO_APP_OBSTACLES { {CPPO_OBSTACLE_SPHERE, {x, y, z}, {r, 0, 0}}, ... }"
#endif
#endif

#endif /* CPPO_SCENARIO_H */
