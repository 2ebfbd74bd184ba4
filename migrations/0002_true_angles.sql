-- The charger's angles against the true socket, where the station knows it (a simulated
-- station; NULL elsewhere and in sessions stored before this migration).
ALTER TABLE telemetry ADD COLUMN true_theta_x_rad REAL;
ALTER TABLE telemetry ADD COLUMN true_theta_y_rad REAL;
ALTER TABLE telemetry ADD COLUMN true_yaw_rad REAL;
