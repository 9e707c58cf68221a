/* FrictionPendulum: the arm of arm.c with Coulomb + Stribeck + viscous
 * friction.  A separate translation unit (rather than only a -D flag) so that
 * an importer rebuilding from sources/ needs no preprocessor definitions. */
#define ARM_FRICTION 1
#include "arm.c"
