//! Safe navigation task for the Crazyflie: goal-reaching reward, obstacle cost, vectorised
//! environments. (Being built.)
