/* Host unit tests of the portable firmware core (Check framework). */
#include <stdlib.h>

#include "tests.h"

int main(void)
{
    SRunner *sr = srunner_create(protocol_suite());
    srunner_add_suite(sr, motor_suite());
    srunner_add_suite(sr, odometry_suite());
    srunner_add_suite(sr, sensors_suite());
    srunner_add_suite(sr, safety_suite());
    srunner_add_suite(sr, robot_suite());
    srunner_run_all(sr, CK_NORMAL);
    int failed = srunner_ntests_failed(sr);
    srunner_free(sr);
    return failed ? EXIT_FAILURE : EXIT_SUCCESS;
}
