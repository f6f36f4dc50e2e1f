! The closed loop (8)-(11) of Bazanella & Reginatto (IEEE TAC 2000) for AUTO-07p: the motor
! (1)-(3) under the IFOC law (4)-(6), state x1, x2 (rotor fluxes, Wb), x3 = w_ref - w (rad/s),
! x4 = u3 (A), written from the equations as printed (the same right-hand side as
! rig/src/theory/closed_loop.rs, ClosedLoop::rhs), with nothing of the rig's closed forms.
!
! Parameters: PAR(1) = T_m, the load torque (N m), the continuation parameter;
! PAR(2..6) = c1 .. c5; PAR(7) = u2_0 (A); PAR(8) = kp; PAR(9) = ki; PAR(12) = w_ref (rad/s);
! PAR(13) = kappa. PAR(10) and PAR(11) are left to AUTO (PAR(11) holds the period at a Hopf
! point). PVLS sets PAR(14) = r = x4 / u2_0, the current the rig parameterises the branch by.

SUBROUTINE FUNC(NDIM,U,ICP,PAR,IJAC,F,DFDU,DFDP)
  IMPLICIT NONE
  INTEGER, INTENT(IN) :: NDIM, ICP(*), IJAC
  DOUBLE PRECISION, INTENT(IN) :: U(NDIM), PAR(*)
  DOUBLE PRECISION, INTENT(OUT) :: F(NDIM)
  DOUBLE PRECISION, INTENT(INOUT) :: DFDU(NDIM,NDIM), DFDP(NDIM,*)
  DOUBLE PRECISION TM, C1, C2, C3, C4, C5, U20, KP, KI, WREF, KAPPA, G, BR

  TM = PAR(1)
  C1 = PAR(2)
  C2 = PAR(3)
  C3 = PAR(4)
  C4 = PAR(5)
  C5 = PAR(6)
  U20 = PAR(7)
  KP = PAR(8)
  KI = PAR(9)
  WREF = PAR(12)
  KAPPA = PAR(13)
  ! The controller's slip gain uses its estimate c1_hat = kappa c1.
  G = KAPPA*C1/U20
  ! Electrical torque minus load and friction at the reference speed.
  BR = C5*(U(2)*U(4) - U20*U(1)) - TM - C3/C4*WREF
  F(1) = -C1*U(1) + C2*U(4) - G*U(2)*U(4)
  F(2) = -C1*U(2) + C2*U20 + G*U(1)*U(4)
  F(3) = -C3*U(3) - C4*BR
  F(4) = (KI - KP*C3)*U(3) - KP*C4*BR
END SUBROUTINE FUNC

! The starting point is passed by the driver (U and PAR of the run): the zero-torque
! equilibrium x = (0, c2 u2_0 / c1, 0, 0) at T_m = -(c3/c4) w_ref.
SUBROUTINE STPNT(NDIM,U,PAR,T)
  IMPLICIT NONE
  INTEGER, INTENT(IN) :: NDIM
  DOUBLE PRECISION, INTENT(INOUT) :: U(NDIM), PAR(*)
  DOUBLE PRECISION, INTENT(IN) :: T
END SUBROUTINE STPNT

SUBROUTINE PVLS(NDIM,U,PAR)
  IMPLICIT NONE
  INTEGER, INTENT(IN) :: NDIM
  DOUBLE PRECISION, INTENT(IN) :: U(NDIM)
  DOUBLE PRECISION, INTENT(INOUT) :: PAR(*)
  PAR(14) = U(4)/PAR(7)
END SUBROUTINE PVLS

SUBROUTINE BCND
END SUBROUTINE BCND

SUBROUTINE ICND
END SUBROUTINE ICND

SUBROUTINE FOPT
END SUBROUTINE FOPT
