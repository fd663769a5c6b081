#ifndef FW_TESTS_H
#define FW_TESTS_H

#include <check.h>

Suite *protocol_suite(void);
Suite *motor_suite(void);
Suite *odometry_suite(void);
Suite *sensors_suite(void);
Suite *safety_suite(void);
Suite *robot_suite(void);

#endif
